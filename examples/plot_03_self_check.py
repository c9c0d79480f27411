"""
The self-check: told when the answer cannot be trusted
======================================================

Every embedding is checked against its own local unfoldings, with no ground truth: the distortion
of each point's local map, the points whose map is folded, the points whose nearest neighbours in
the output come from outside their neighbourhood. Here a 3-D box rolled up in R^5 is embedded in 2-D
(one dimension too few): the estimator says so with a :class:`sakecli.errors.SakeWarning`, and the
per-point distortion shows where. The same box in 3-D passes.
"""

import warnings

import matplotlib.pyplot as plt

from sakecli import SAKE
from sakecli.data.generators import rolled_box
from sakecli.errors import SakeWarning

X, U = rolled_box(1500, seed=0)

for d in (2, 3):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", SakeWarning)
        model = SAKE(n_components=d).fit(X)
    said = [str(w.message) for w in caught if issubclass(w.category, SakeWarning)]
    print(f"n_components = {d}: {said[0][:160] + '...' if said else 'no warning'}")
    if d == 2:
        Z2, distortion = model.embedding_, model.distortion_

# %%
# The 2-D embedding coloured by each point's distortion (0 is an isometric local map; the page of
# ``sake view`` rings the points above log 2 / 2 in red).

fig, ax = plt.subplots(figsize=(6, 3.5))
s = ax.scatter(Z2[:, 0], Z2[:, 1], c=distortion, s=4, cmap="magma")
fig.colorbar(s, ax=ax, label="distortion")
ax.set_title("a 3-D box in 2-D: the self-check fails")
ax.set_aspect("equal", adjustable="datalim")
fig.tight_layout()
plt.show()
