# Figs. 1 and 12 (light stage): 221 RGB images 608 x 456 (points in R^831744) of one static scene lit
# from 221 directions; the truth is the light's (azimuth, elevation). Render the images first:
# python data_scripts/make_lightstage.py (writes data/lightstage).
output: ../runs/fig12_lightstage
data:
  images: ../data/lightstage
dim: 2
graph: {k: 8}
neighborhoods: {K: 16}
