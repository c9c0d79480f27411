# Fig. 5 (geodesic curvature correction): coarse, irregularly sampled Swiss roll; paper: k = K = 12.
output: ../runs/fig05_swiss_roll_irregular
data:
  generator: swiss_roll_irregular
  n: 1500
  seed: 0
dim: 2
graph: {k: 12}
neighborhoods: {K: 12}
