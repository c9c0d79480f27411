# Fig. 13 (inset): the bar (radius 0.5, length 4) twisted by 90 degrees: the bottom (z < 0.2) is
# pinned, the top (z > 3.8) is rotated by 90 degrees about the bar's axis.
output: ../runs/fig13_bar_twist
input: ../data/meshes/bar.off
neighborhoods: {K: 12}
handles:
  - name: bottom
    box: {min: [-1, -1, -1], max: [1, 1, 0.2]}
  - name: top
    box: {min: [-1, -1, 3.8], max: [1, 1, 5]}
    motion: {axis: [0, 0, 1], angle: 90, center: [0, 0, 4]}
