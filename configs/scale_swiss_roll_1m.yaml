# Scale check of the full solve: a clean Swiss roll of one million points, (k, K) = (10, 20), no landmarks
# (solve.landmarks: auto would embed it in landmark mode; benchmarks/results/scale.md compares the two).
#   /usr/bin/time -v sake run configs/scale_swiss_roll_1m.yaml
# With CHOLMOD (make install-fast) this takes about 8-10 minutes on 2 cores and under 12 GiB;
# benchmarks/results/speed.md has the measured numbers.
output: ../runs/scale_swiss_roll_1m
data:
  generator: swiss_roll
  n: 1000000
  seed: 0
dim: 2
graph: {k: 10}
neighborhoods: {K: 20}
solve: {landmarks: none}
