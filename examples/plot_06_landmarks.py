"""
Landmark mode: solve on a few, place the rest
=============================================

The full solve factorizes one sparse n x n matrix. Landmark mode solves the problem on N
well-spread points (one per cell of a voxel grid) and places every other point from them, one
compiled pass per point, as ``transform`` places new points. At the default ``landmarks='auto'`` it
starts at 50,000 points; here it is asked for explicitly on 4,000 points, with 800 landmarks, and
compared with the full solve. At this size both take seconds; the gain grows with n (1,000,000
points: 19 s at ``auto`` against 206 s for the full solve, in the benchmarks).
"""

import time

import matplotlib.pyplot as plt

from sakecli import SAKE
from sakecli.core.quality import affine_error
from sakecli.data.generators import swiss_roll

X, U = swiss_roll(4000, seed=1)
results = {}
for landmarks in ("none", 800):
    start = time.perf_counter()
    model = SAKE(n_components=2, landmarks=landmarks)
    Z = model.fit_transform(X)
    results[landmarks] = (Z, time.perf_counter() - start, model)
    print(f"landmarks = {landmarks!s:4}: affine_error {affine_error(Z, U):.1e}, {results[landmarks][1]:.1f} s")

# %%
# The landmarks (black) and the placed points, coloured by the first ground-truth coordinate.

Z, _, model = results[800]
fig, axes = plt.subplots(1, 2, figsize=(10, 3.2))
for ax, (key, (E, _, _)) in zip(axes, results.items()):
    ax.scatter(E[:, 0], E[:, 1], c=U[:, 0], s=2, cmap="viridis")
    ax.set_title(f"landmarks = {key}: affine_error {affine_error(E, U):.1e}")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xticks([])
    ax.set_yticks([])
rows = model.landmark_rows_
axes[1].scatter(Z[rows, 0], Z[rows, 1], s=2, c="k")
fig.tight_layout()
plt.show()
