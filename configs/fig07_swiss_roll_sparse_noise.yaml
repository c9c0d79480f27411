# Fig. 7 (sparse noise): Swiss roll, 10% of the points moved by U(-1, 1) along the normal;
# paper: k = 15, K = 30.
# Fig. 9 (bottom) plots this run's per-point mds_residual and relative_position_error (embedding.h5).
output: ../runs/fig07_swiss_roll_sparse_noise
data:
  generator: swiss_roll_sparse_noise
  n: 2000
  seed: 0
  noise: 1.0
  params: {noise_fraction: 0.1}
dim: 2
graph: {k: 15}
neighborhoods: {K: 30}
