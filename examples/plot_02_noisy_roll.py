"""
A noisy Swiss roll
==================

Points moved off their manifold by Gaussian noise along the normal (σ = 0.28, as in Fig. 8 of the
paper). SAKE measures the noise level, projects the points onto the manifold they sample (moving
least squares) and embeds the projection with the clean defaults; the input is left as it was.
Isomap on the same noisy points, for comparison.
"""

import matplotlib.pyplot as plt
from sklearn.manifold import Isomap

from sakecli import SAKE
from sakecli.core.quality import affine_error
from sakecli.data.generators import swiss_roll_gaussian_noise

X, U = swiss_roll_gaussian_noise(2000, seed=0)

model = SAKE(n_components=2)
Z = model.fit_transform(X)
Z_isomap = Isomap(n_neighbors=15, n_components=2).fit_transform(X)

# %%
# What the estimator measured: the noise level (above 3e-4 the data count as noisy), the estimated
# noise sigma, the patch size of the projection, and the (k, K) it used.

print(
    f"noise level {model.noise_level_:.2e}, sigma {model.noise_sigma_:.3f}, "
    f"patch {model.denoise_patch_} points, k = {model.n_neighbors_}, K = {model.n_geodesic_neighbors_}"
)

# %%
fig, axes = plt.subplots(1, 2, figsize=(8, 3.2))
for ax, (name, E) in zip(axes, [("SAKE (projected first)", Z), ("Isomap (k = 15)", Z_isomap)]):
    ax.scatter(E[:, 0], E[:, 1], c=U[:, 0], s=3, cmap="viridis")
    ax.set_title(f"{name}\naffine_error {affine_error(E, U):.1e}")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xticks([])
    ax.set_yticks([])
fig.tight_layout()
plt.show()
