"""
A sequence of poses: ``Deformer.update``
========================================

For an animation, set a :class:`sakecli.Deformer` up once (neighbourhoods, inside poles, the
factorized quadratic form) and ask it for each next pose: every frame starts from the previous one
and runs a few accelerated rigidity iterations. Here the top of a bar swings through 120 degrees in
eight frames while its bottom stays pinned; ``sake deform`` with a ``frames:`` section plays the
same kind of sequence from a config and writes one mesh per frame.
"""

import matplotlib.pyplot as plt
import numpy as np

import sakecli
from sakecli.core.deform.inputs import rigid_motion
from sakecli.core.deform.mesh import bar_mesh

V, F = bar_mesh(radius=0.5, length=4.0, segments=24)
bottom = np.flatnonzero(V[:, 2] <= 0.2)
top = np.flatnonzero(V[:, 2] >= 3.8)
handles = np.concatenate([bottom, top])

deformer = sakecli.Deformer(V, handles, faces=F, K=12, poles=20, refine=12)

# %%
# One target per frame: the top turned about the y axis by a growing angle and carried to the end
# of the arc of that angle (length 4, the bar's), so the bar bends a little more in each frame; the
# last pose is the bar bend of the previous example.

frames = []
angles = np.linspace(15, 120, 8)
for angle in angles:
    t = np.radians(angle)
    curvature = t / 4.0
    shift = [(1 - np.cos(t)) / curvature, 0, np.sin(t) / curvature - 4]
    targets = np.concatenate(
        [V[bottom], rigid_motion(V[top], axis=[0, 1, 0], angle=angle, center=[0, 0, 4], translate=shift)]
    )
    frames.append(deformer.update(targets))
print(f"{len(frames)} frames of {len(V)} vertices each")

# %%
# Seen from the side, the vertices of the bar's middle plane (y = 0) in every frame, over the rest
# shape (grey).

side = np.flatnonzero(np.abs(V[:, 1]) < 0.05)
fig, ax = plt.subplots(figsize=(6, 4.5))
ax.plot(V[side, 0], V[side, 2], ".", ms=2, c="0.7")
colors = plt.cm.viridis(np.linspace(0, 1, len(frames)))
for angle, P, c in zip(angles, frames, colors):
    ax.plot(P[side, 0], P[side, 2], ".", ms=2, color=c)
    ax.annotate(f"{angle:.0f}°", P[top].mean(0)[[0, 2]], fontsize=8, color=c, xytext=(4, 4), textcoords="offset points")
ax.set_aspect("equal")
ax.set_xlabel("x")
ax.set_ylabel("z")
ax.set_title("the bar's frames (bottom pinned, top turned)")
fig.tight_layout()
plt.show()
