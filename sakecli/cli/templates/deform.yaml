# An example deformation config, written by `sake init`: a bar (bar.off, radius 0.5, length 4) bent by
# 90 degrees.  Run it with
#
#   sake deform deform.yaml       # needs: pip install "sakecli[mesh]" (trimesh reads and writes meshes)
#   sake view deform/deform.h5    # the rest and deformed shapes side by side
#
# Handles are groups of vertices picked by a box, a sphere or indices; a group without a motion or
# targets is pinned.  Every path is relative to this file's folder.

output: deform                   # folder for deform.h5 and the deformed mesh
input: bar.off                   # a triangle mesh (.obj, .off, .ply) or a point set (.npy, (n, 3))
neighborhoods: {K: 12}           # points per neighbourhood
poles: 20                        # inside points on the medial axis that keep the volume
refine: 20                       # as-rigid-as-possible refinement iterations after the spectral pose
handles:
  - name: bottom                 # pinned
    box: {min: [-1, -1, -1], max: [1, 1, 0.2]}
  - name: top                    # moved rigidly: rotated about y through its centre, then translated
    box: {min: [-1, -1, 3.8], max: [1, 1, 5]}
    motion: {axis: [0, 1, 0], angle: 90, center: [0, 0, 4], translate: [2.546, 0, -1.454]}
