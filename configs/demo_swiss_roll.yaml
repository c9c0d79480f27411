# The demo: a clean Swiss roll (n = 2000) embedded in 2D.
output: ../runs/demo_swiss_roll
data:
  generator: swiss_roll
  n: 2000
  seed: 0
dim: 2
graph: {k: 12}
neighborhoods: {K: 12}
local: {correction: true}
solve: {rescale: true}
