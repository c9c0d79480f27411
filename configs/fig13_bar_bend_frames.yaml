# Fig. 13 as an animation: the 120-degree arc bend of configs/fig13_bar_bend.yaml played in 30 frames,
# one mesh per frame in frames/.  Every frame is a keyframe on the arc: frame k turns the top by 4k degrees
# and sets the bar's end at the end of a circular arc of length 4 turning that much (R = 4 / angle,
# translate (R (1 - cos), 0, R sin - 4)), an isometric bend at every frame.  A single keyframe interpolated
# over 30 frames would move the top's centre along the straight line to the last pose, shorter than the
# arc: the middle frames would press the bar (60 degrees: 3.17 from the base against the arc's 3.82; -9.5%
# volume).  Each frame starts from the previous one: 12 refinement iterations per frame, 20 inside poles.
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
  keyframes:
    - {top: {motion: {axis: [0, 1, 0], angle: 4, center: [0, 0, 4], translate: [0.139570, 0, -0.003248]}}}
    - {top: {motion: {axis: [0, 1, 0], angle: 8, center: [0, 0, 4], translate: [0.278799, 0, -0.012984]}}}
    - {top: {motion: {axis: [0, 1, 0], angle: 12, center: [0, 0, 4], translate: [0.417350, 0, -0.029179]}}}
    - {top: {motion: {axis: [0, 1, 0], angle: 16, center: [0, 0, 4], translate: [0.554885, 0, -0.051786]}}}
    - {top: {motion: {axis: [0, 1, 0], angle: 20, center: [0, 0, 4], translate: [0.691072, 0, -0.080738]}}}
    - {top: {motion: {axis: [0, 1, 0], angle: 24, center: [0, 0, 4], translate: [0.825580, 0, -0.115951]}}}
    - {top: {motion: {axis: [0, 1, 0], angle: 28, center: [0, 0, 4], translate: [0.958087, 0, -0.157323]}}}
    - {top: {motion: {axis: [0, 1, 0], angle: 32, center: [0, 0, 4], translate: [1.088275, 0, -0.204733]}}}
    - {top: {motion: {axis: [0, 1, 0], angle: 36, center: [0, 0, 4], translate: [1.215836, 0, -0.258043]}}}
    - {top: {motion: {axis: [0, 1, 0], angle: 40, center: [0, 0, 4], translate: [1.340467, 0, -0.317098]}}}
    - {top: {motion: {axis: [0, 1, 0], angle: 44, center: [0, 0, 4], translate: [1.461877, 0, -0.381728]}}}
    - {top: {motion: {axis: [0, 1, 0], angle: 48, center: [0, 0, 4], translate: [1.579785, 0, -0.451745]}}}
    - {top: {motion: {axis: [0, 1, 0], angle: 52, center: [0, 0, 4], translate: [1.693921, 0, -0.526947]}}}
    - {top: {motion: {axis: [0, 1, 0], angle: 56, center: [0, 0, 4], translate: [1.804028, 0, -0.607118]}}}
    - {top: {motion: {axis: [0, 1, 0], angle: 60, center: [0, 0, 4], translate: [1.909859, 0, -0.692027]}}}
    - {top: {motion: {axis: [0, 1, 0], angle: 64, center: [0, 0, 4], translate: [2.011185, 0, -0.781431]}}}
    - {top: {motion: {axis: [0, 1, 0], angle: 68, center: [0, 0, 4], translate: [2.107788, 0, -0.875075]}}}
    - {top: {motion: {axis: [0, 1, 0], angle: 72, center: [0, 0, 4], translate: [2.199467, 0, -0.972693]}}}
    - {top: {motion: {axis: [0, 1, 0], angle: 76, center: [0, 0, 4], translate: [2.286036, 0, -1.074008]}}}
    - {top: {motion: {axis: [0, 1, 0], angle: 80, center: [0, 0, 4], translate: [2.367324, 0, -1.178734]}}}
    - {top: {motion: {axis: [0, 1, 0], angle: 84, center: [0, 0, 4], translate: [2.443178, 0, -1.286576]}}}
    - {top: {motion: {axis: [0, 1, 0], angle: 88, center: [0, 0, 4], translate: [2.513463, 0, -1.397233]}}}
    - {top: {motion: {axis: [0, 1, 0], angle: 92, center: [0, 0, 4], translate: [2.578060, 0, -1.510397]}}}
    - {top: {motion: {axis: [0, 1, 0], angle: 96, center: [0, 0, 4], translate: [2.636867, 0, -1.625754]}}}
    - {top: {motion: {axis: [0, 1, 0], angle: 100, center: [0, 0, 4], translate: [2.689803, 0, -1.742987]}}}
    - {top: {motion: {axis: [0, 1, 0], angle: 104, center: [0, 0, 4], translate: [2.736803, 0, -1.861775]}}}
    - {top: {motion: {axis: [0, 1, 0], angle: 108, center: [0, 0, 4], translate: [2.777820, 0, -1.981795]}}}
    - {top: {motion: {axis: [0, 1, 0], angle: 112, center: [0, 0, 4], translate: [2.812827, 0, -2.102724]}}}
    - {top: {motion: {axis: [0, 1, 0], angle: 116, center: [0, 0, 4], translate: [2.841814, 0, -2.224238]}}}
    - {top: {motion: {axis: [0, 1, 0], angle: 120, center: [0, 0, 4], translate: [2.864789, 0, -2.346013]}}}
