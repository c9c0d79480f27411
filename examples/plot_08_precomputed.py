"""
A precomputed distance graph
============================

When only distances are known (a kNN graph from another library, a distance matrix), pass them with
``metric='precomputed'``: a sparse (n, n) graph of each point's nearest distances, or a dense
distance matrix. SAKE unfolds each neighbourhood from the graph's shortest paths. Isomap on the same
graph for comparison; both never see the coordinates.
"""

import matplotlib.pyplot as plt
from sklearn.manifold import Isomap
from sklearn.neighbors import kneighbors_graph

from sakecli import SAKE
from sakecli.core.quality import affine_error
from sakecli.data.generators import s_shape

X, U = s_shape(1500, seed=0)
# each point's 13 nearest distances (Isomap with 12 neighbours reads the point itself as one)
G = kneighbors_graph(X, n_neighbors=13, mode="distance")  # sparse (1500, 1500)

model = SAKE(n_components=2, metric="precomputed")
Z = model.fit_transform(G)
Z_isomap = Isomap(n_neighbors=12, n_components=2, metric="precomputed").fit_transform(G)

# %%
# ``edge_stretch_`` is how far the embedding's edge lengths are from the graph's (median relative
# error); the self-check warns when the graph is too sparse to tell.

print(f"edge stretch {model.edge_stretch_:.3f}")

fig, axes = plt.subplots(1, 3, figsize=(12, 3.5))
ax = fig.add_subplot(1, 3, 1, projection="3d")
axes[0].remove()
ax.scatter(*X.T, c=U[:, 0], s=3, cmap="viridis")
ax.set_axis_off()
ax.set_title("the points (only their graph is used)")
for ax, (name, E) in zip(axes[1:], [("SAKE from the graph", Z), ("Isomap from the graph", Z_isomap)]):
    ax.scatter(E[:, 0], E[:, 1], c=U[:, 0], s=3, cmap="viridis")
    ax.set_title(f"{name}\naffine_error {affine_error(E, U):.1e}")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xticks([])
    ax.set_yticks([])
fig.tight_layout()
plt.show()
