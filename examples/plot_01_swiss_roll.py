"""
Swiss roll: SAKE against Isomap and LTSA
========================================

A Swiss roll is a rectangle rolled up in 3-D: its ideal 2-D embedding is the flat rectangle itself,
with true lengths. SAKE recovers it through one sparse eigensolve; scikit-learn's Isomap and LTSA are
shown on the same points with their usual neighbour counts. ``affine_error`` compares each result
with the ground truth after the best affine map, so a correct embedding scores near zero whatever
its orientation.
"""

import matplotlib.pyplot as plt
from sklearn.manifold import Isomap, LocallyLinearEmbedding

from sakecli import SAKE
from sakecli.core.quality import affine_error
from sakecli.data.generators import swiss_roll

X, U = swiss_roll(1000, seed=0)

# %%
# Fit the three methods: SAKE chooses its neighbourhood sizes from the data.

results = {
    "SAKE": SAKE(n_components=2).fit_transform(X),
    "Isomap (k = 10)": Isomap(n_neighbors=10, n_components=2).fit_transform(X),
    "LTSA (k = 12)": LocallyLinearEmbedding(n_neighbors=12, n_components=2, method="ltsa").fit_transform(X),
}

# %%
# Each embedding coloured by the first ground-truth coordinate (along the roll).

fig = plt.figure(figsize=(12, 3.2))
ax = fig.add_subplot(1, 4, 1, projection="3d")
ax.scatter(*X.T, c=U[:, 0], s=3, cmap="viridis")
ax.set_title(f"input (n = {len(X)})")
ax.set_axis_off()
for j, (name, Z) in enumerate(results.items()):
    ax = fig.add_subplot(1, 4, j + 2)
    ax.scatter(Z[:, 0], Z[:, 1], c=U[:, 0], s=3, cmap="viridis")
    ax.set_title(f"{name}\naffine_error {affine_error(Z, U):.1e}")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xticks([])
    ax.set_yticks([])
fig.tight_layout()
plt.show()
