# Fig. 2 (affine precision): an irregularly (uniformly at random) sampled flat patch in R^3.
output: ../runs/fig02_flat_patch
data:
  generator: flat_patch
  n: 2000
  seed: 0
dim: 2
