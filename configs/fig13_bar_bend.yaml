# Fig. 13: 120-degree arc bend of a bar (radius 0.5, length 4).  The bottom (z < 0.2) is pinned; the
# top (z > 3.8) is moved rigidly so that the end of the bar sits at the end of a circular arc of
# length 4 turning 120 degrees about y (an isometric bend): radius R = 4 / (2 pi / 3), end point
# (R (1 - cos 120), 0, R sin 120), end tangent rotated by 120 degrees.
#
#   sake deform configs/fig13_bar_bend.yaml                      # with 20 inside poles + 20 refinement iterations
#   sake deform configs/fig13_bar_bend.yaml --set poles=0 --set refine=0 --set output=runs/fig13_bar_bend_plain
output: ../runs/fig13_bar_bend
input: ../data/meshes/bar.off
neighborhoods: {K: 12}
poles: 20
refine: 20
handles:
  - name: bottom
    box: {min: [-1, -1, -1], max: [1, 1, 0.2]}
  - name: top
    box: {min: [-1, -1, 3.8], max: [1, 1, 5]}
    motion: {axis: [0, 1, 0], angle: 120, center: [0, 0, 4], translate: [2.864789, 0, -2.346013]}
