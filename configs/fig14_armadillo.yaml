# Fig. 14: the armadillo (26k vertices, y up).  The feet are pinned, the left hand is raised by
# 40 degrees about the z axis through the shoulder, the right hand stays where it is.
output: ../runs/fig14_armadillo
input: ../data/meshes/armadillo.off
neighborhoods: {K: 12}
handles:
  - name: feet
    box: {min: [-100, -100, -100], max: [100, -45, 100]}
  - name: left_hand
    box: {min: [45, 55, -100], max: [100, 100, 100]}
    motion: {axis: [0, 0, 1], angle: 40, center: [35, 60, -20]}
  - name: right_hand
    box: {min: [-100, 55, -100], max: [-45, 100, 100]}
