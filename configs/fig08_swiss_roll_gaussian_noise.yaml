# Fig. 8 (Gaussian noise): Swiss roll with normal noise of standard deviation 0.28; paper: k = 15, K = 75.
# Fig. 9 (top) plots this run's per-point mds_residual and relative_position_error (embedding.h5).
output: ../runs/fig08_swiss_roll_gaussian_noise
data:
  generator: swiss_roll_gaussian_noise
  n: 2000
  seed: 0
  noise: 0.28
dim: 2
graph: {k: 15}
neighborhoods: {K: 75}
