# Fig. 14: the bunny (10k vertices, y up).  Two handle groups: the base is pinned, the ears are
# tilted back by 30 degrees about z through the top of the head.
output: ../runs/fig14_bunny
input: ../data/meshes/bunny10k.obj
neighborhoods: {K: 12}
handles:
  - name: base
    box: {min: [-1, -1, -1], max: [1, -0.47, 1]}
  - name: ears
    box: {min: [-1, 0.38, -1], max: [0.1, 1, 1]}
    motion: {axis: [0, 0, 1], angle: -30, center: [-0.1, 0.25, 0]}
