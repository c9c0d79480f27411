# Fig. 6 (bumps): two-bump height field on a regular 40 x 40 grid; paper: SAKE k = 8, K = 24.
# Curved in two directions: the truth is the grid parameter (x, y), not an isometry.
output: ../runs/fig06_two_bumps
data:
  generator: two_bumps
  params: {n_side: 40}
dim: 2
graph: {k: 8}
neighborhoods: {K: 24}
