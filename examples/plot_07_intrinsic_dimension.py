"""
Intrinsic dimension: how many coordinates?
==========================================

Before embedding, the target dimension d has to be chosen. :func:`sakecli.estimate_dimension`
(``sake dimension CONFIG`` on the command line) gives an estimate with its evidence: the
Levina-Bickel maximum-likelihood estimate, the spectrum of local PCA, and a test on Q itself (each
candidate d is embedded and judged by how well the result keeps the local unfoldings). Here a helix
(d = 1), a Swiss roll (d = 2) and a rolled 3-D box in R^5 (d = 3).
"""

import matplotlib.pyplot as plt
import numpy as np

from sakecli import estimate_dimension
from sakecli.data.generators import helix, rolled_box, swiss_roll

datasets = {
    "helix (d = 1)": helix(500, seed=0)[0],
    "Swiss roll (d = 2)": swiss_roll(1500, seed=0)[0],
    "rolled box in R^5 (d = 3)": rolled_box(1500, seed=0)[0],
}
estimates = {name: estimate_dimension(X, max_dim=4) for name, X in datasets.items()}
for name, e in estimates.items():
    print(f"{name:28s} estimate {e['estimate']}  (MLE {e['mle']:.2f}, local PCA {e['pca']}, Q test {e['q']})")

# %%
# The evidence: the cumulative spectrum of local PCA (the variance a local d-plane keeps; the
# dimension is where it reaches the plateau) and the Q test's error for each candidate d.

fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))
for name, e in estimates.items():
    cumulative = np.asarray(e["pca_cumulative"])
    axes[0].plot(np.arange(1, len(cumulative) + 1), cumulative, "o-", label=name)
    if e["q"] is not None:
        axes[1].semilogy(e["q_candidates"], e["q_errors"], "o-", label=name)
axes[0].set_xlabel("d")
axes[0].set_ylabel("local variance kept")
axes[0].set_title("local PCA")
axes[1].set_xlabel("candidate d")
axes[1].set_ylabel("median relative position error")
axes[1].set_title("test on Q")
for ax in axes:
    ax.legend(fontsize=8)
fig.tight_layout()
plt.show()
