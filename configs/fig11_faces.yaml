# Fig. 11 (faces): 698 grayscale 64 x 64 images (points in R^4096) of a rendered head; the truth is the
# camera (pan, tilt). Render the images first: python data_scripts/make_faces.py (writes data/faces).
# Paper: k = 6, K = 36.
output: ../runs/fig11_faces
data:
  images: ../data/faces
dim: 2
graph: {k: 6}
neighborhoods: {K: 36}
