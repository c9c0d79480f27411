"""
Deforming a mesh: a bar bent with and without inside poles
==========================================================

:func:`sakecli.deform` moves a mesh so that a few handle vertices reach their targets while every
neighbourhood stays as rigid as possible (the paper's §4, Fig. 13): the bottom of a bar is pinned,
its top turned by 120 degrees. Without volume terms the surface bends like an inextensible shell and
its section flattens; twenty *inside poles*, points on the medial axis tied to the surface, keep
it round.
"""

import matplotlib.pyplot as plt
import numpy as np

import sakecli
from sakecli.core.deform.inputs import rigid_motion
from sakecli.core.deform.mesh import bar_mesh, mesh_edges
from sakecli.core.deform.metrics import edge_length_change, section_roundness

V, F = bar_mesh(radius=0.5, length=4.0, segments=24)
bottom = np.flatnonzero(V[:, 2] <= 0.2)
top = np.flatnonzero(V[:, 2] >= 3.8)
handles = np.concatenate([bottom, top])
moved_top = rigid_motion(V[top], axis=[0, 1, 0], angle=120, center=[0, 0, 4], translate=[2.864789, 0, -2.346013])
targets = np.concatenate([V[bottom], moved_top])
# the ring of vertices half way up: its roundness is 1 for a circle, 0 for a flat section
z_mid = V[np.argmin(np.abs(V[:, 2] - 2.0)), 2]
ring = np.flatnonzero((np.abs(V[:, 2] - z_mid) < 1e-9) & (np.linalg.norm(V[:, :2], axis=1) > 0.49))

poses = {poles: sakecli.deform(V, handles, targets, faces=F, K=12, poles=poles, refine=20) for poles in (0, 20)}
for poles, Z in poses.items():
    print(
        f"poles = {poles:2d}: section roundness {section_roundness(Z[ring]):.2f}, "
        f"edge-length change {edge_length_change(V, Z, mesh_edges(F)):.3f}"
    )

# %%
fig = plt.figure(figsize=(11, 4))
for j, (title, P) in enumerate([("rest", V), ("no poles", poses[0]), ("20 inside poles", poses[20])]):
    ax = fig.add_subplot(1, 3, j + 1, projection="3d")
    ax.plot_trisurf(P[:, 0], P[:, 1], P[:, 2], triangles=F, color="lightsteelblue", edgecolor="0.4", linewidth=0.1)
    ax.scatter(*P[handles].T, s=2, c="crimson")
    ax.set_title(title)
    ax.set_box_aspect(np.ptp(P, axis=0))
    ax.view_init(elev=5, azim=-90)
    ax.set_axis_off()
fig.tight_layout()
plt.show()
