"""
New points without refitting: ``transform``
===========================================

A fitted :class:`sakecli.SAKE` places new points into its embedding without solving again: each
new point's nearest fitted points and geodesic neighbourhood are found, the neighbourhood is
unfolded, and the point is placed by the affine map that takes the unfolding to the embedding. Here
the model is fitted on 1500 points of a Swiss roll and 500 points it never saw are placed. A
training row given to ``transform`` gets exactly its fitted coordinate.
"""

import matplotlib.pyplot as plt
import numpy as np

from sakecli import SAKE
from sakecli.core.quality import affine_error
from sakecli.data.generators import swiss_roll

X_all, U_all = swiss_roll(2000, seed=3)
X, U = X_all[:1500], U_all[:1500]
X_new, U_new = X_all[1500:], U_all[1500:]

model = SAKE(n_components=2).fit(X)
Z = model.embedding_
Z_new = model.transform(X_new)

# %%
# The placed points are judged against their ground truth in the frame of the fit: the affine map
# that best takes the truth to the fitted embedding is applied to the new points' truth.

A, *_ = np.linalg.lstsq(np.column_stack([U, np.ones(len(U))]), Z, rcond=None)
expected = np.column_stack([U_new, np.ones(len(U_new))]) @ A
gap = np.linalg.norm(Z_new - expected, axis=1) / np.sqrt(np.mean(np.sum((Z - Z.mean(0)) ** 2, axis=1)))
print(
    f"fit affine_error {affine_error(Z, U):.1e}; new points: median gap {np.median(gap):.1e}, "
    f"largest {gap.max():.1e} (relative to the embedding's size)"
)
print("a training row comes back as its fitted coordinate:", np.array_equal(model.transform(X[:5]), Z[:5]))

# %%
fig, ax = plt.subplots(figsize=(6, 3.5))
ax.scatter(Z[:, 0], Z[:, 1], s=3, c="0.75", label="fitted (1500)")
ax.scatter(Z_new[:, 0], Z_new[:, 1], s=5, c=U_new[:, 0], cmap="viridis", label="placed by transform (500)")
ax.set_aspect("equal", adjustable="datalim")
ax.legend(loc="upper right", fontsize=8)
ax.set_title("out-of-sample points")
fig.tight_layout()
plt.show()
