# Fig. 3 (non-simply connected manifold): S-shape with a hole, uniform in area; paper: k = K = 12.
output: ../runs/fig03_s_shape_hole
data:
  generator: s_shape_hole
  n: 2000
  seed: 0
  params: {height: 4.0, hole_radius: 1.0}
dim: 2
graph: {k: 12}
neighborhoods: {K: 12}
