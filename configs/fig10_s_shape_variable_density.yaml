# Fig. 10 (variable density and noise): S-shape whose density grows 8x along the arc,
# Gaussian normal noise sigma = 0.05.
output: ../runs/fig10_s_shape_variable_density
data:
  generator: s_shape_variable_density
  n: 2000
  seed: 0
  noise: 0.05
  params: {density_ratio: 8.0}
dim: 2
