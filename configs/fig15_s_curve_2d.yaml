# Fig. 15 (choice of dimensionality): a planar S-shaped band in R^2 reduced to 1-D; the truth is the
# arc length along the S. Try --set dim=2 (returns the input shape) or compare with a 3-D request.
output: ../runs/fig15_s_curve_2d
data:
  generator: s_curve_2d
  n: 1000
  seed: 0
  params: {width: 0.2}
dim: 1
graph: {k: 10}
neighborhoods: {K: 40}
