# Fig. 13 as an animation: the 120-degree arc bend of configs/fig13_bar_bend.yaml played in 30 frames
# (the top's motion interpolated from the rest pose), one mesh per frame in frames/.  Each frame starts
# from the previous one: 12 refinement iterations per frame, 20 inside poles.
#
#   sake deform configs/fig13_bar_bend_frames.yaml
output: ../runs/fig13_bar_bend_frames
input: ../data/meshes/bar.off
neighborhoods: {K: 12}
poles: 20
refine: 12
handles:
  - name: bottom
    box: {min: [-1, -1, -1], max: [1, 1, 0.2]}
  - name: top
    box: {min: [-1, -1, 3.8], max: [1, 1, 5]}
frames:
  count: 30
  keyframes:
    - {top: {motion: {axis: [0, 1, 0], angle: 120, center: [0, 0, 4], translate: [2.864789, 0, -2.346013]}}}
