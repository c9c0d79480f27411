"""
An image collection: a rendered head
====================================

Each image is a point in R^D with one coordinate per pixel. Here 300 renderings (32 x 32 pixels,
D = 1024) of one head mesh seen from random camera pans and tilts under one fixed light: the small
numpy renderer of :mod:`paper.render` that makes the stand-in for
the paper's faces data set. SAKE embeds the images in 2-D from pixel differences alone; the axes it
finds follow the pan and the tilt of the camera.
"""

import matplotlib.pyplot as plt
import numpy as np

from paper.render import faces_images
from sakecli import SAKE

images, params = faces_images(n=300, size=32, seed=0, light_range=(0.0, 0.0))
X = images.reshape(len(images), -1)  # (300, 1024)

model = SAKE(n_components=2)
Z = model.fit_transform(X)
print(f"noise level {model.noise_level_:.1e}: k = {model.n_neighbors_}, K = {model.n_geodesic_neighbors_}")

# %%
# The embedding coloured by the camera's pan and by its tilt, and a few of the images drawn at
# their places.

fig, axes = plt.subplots(1, 3, figsize=(13, 4))
for ax, j, name in [(axes[0], 0, "pan"), (axes[1], 1, "tilt")]:
    s = ax.scatter(Z[:, 0], Z[:, 1], c=params[:, j], s=8, cmap="coolwarm")
    fig.colorbar(s, ax=ax, label=f"{name} (degrees)")
    ax.set_title(f"SAKE, coloured by {name}")
    ax.set_aspect("equal", adjustable="datalim")
ax = axes[2]
ax.scatter(Z[:, 0], Z[:, 1], s=2, c="0.8")
rng = np.random.default_rng(1)
half = np.ptp(Z, axis=0).max() * 0.045
for i in rng.choice(len(Z), 24, replace=False):
    x, y = Z[i]
    ax.imshow(images[i], cmap="gray", extent=(x - half, x + half, y - half, y + half), zorder=3)
ax.set_xlim(Z[:, 0].min() - 2 * half, Z[:, 0].max() + 2 * half)
ax.set_ylim(Z[:, 1].min() - 2 * half, Z[:, 1].max() + 2 * half)
ax.set_aspect("equal")
ax.set_title("images at their embedded places")
for ax in axes:
    ax.set_xticks([])
    ax.set_yticks([])
fig.tight_layout()
plt.show()
