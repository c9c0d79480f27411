"""Neighborhoods of a deformation (paper §4.2): the samples' (K nearest or mesh rings) and the handles'.

Ragged neighborhoods are ``(nb_ptr, nb_idx)``: neighborhood i is
``nb_idx[nb_ptr[i]:nb_ptr[i + 1]]``, centre first.
"""

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from ..errors import DataError
from ..graph import components, describe_components
from .mesh import mesh_edges

#: each handle's H_h uses all other handles up to this many handles ...
MAX_ALL_HANDLES = 64
#: ... then this many nearest handles plus this many far ones drawn from a spread pool of anchors
HANDLE_NEAR = 16
HANDLE_FAR = 8
HANDLE_ANCHORS = 16


def ragged(lists):
    """(nb_ptr, nb_idx) of a list of index arrays."""
    sizes = np.fromiter((len(a) for a in lists), np.int64, len(lists))
    nb_ptr = np.zeros(len(lists) + 1, np.int64)
    np.cumsum(sizes, out=nb_ptr[1:])
    nb_idx = np.concatenate([np.asarray(a, np.int64) for a in lists]) if lists else np.zeros(0, np.int64)
    return nb_ptr, nb_idx


def farthest_point_sample(P, m, start=0):
    """Indices of m points of P (c, 3) spread by farthest-point sampling from ``start``."""
    c = P.shape[0]
    if m >= c:
        return np.arange(c)
    chosen = np.empty(m, np.int64)
    chosen[0] = start
    dist = np.sum((P - P[start]) ** 2, axis=1)
    for t in range(1, m):
        chosen[t] = int(np.argmax(dist))
        dist = np.minimum(dist, np.sum((P - P[chosen[t]]) ** 2, axis=1))
    return chosen


def knn_neighborhoods(X, K):
    """The K nearest points of every point, centre first.

    Parameters
    ----------
    X : (n, 3)
    K : int

    Returns
    -------
    nb_ptr : (n+1,), nb_idx : (n (K+1),) int64
    """
    n = X.shape[0]
    _, ind = cKDTree(X).query(X, k=K + 1, workers=-1)
    ind = np.asarray(ind, np.int64)
    # a duplicate point may come back before the centre itself: put the centre first
    own = np.arange(n)
    bad = ind[:, 0] != own
    if np.any(bad):
        for i in np.flatnonzero(bad):
            row = [j for j in ind[i] if j != i][:K]
            ind[i] = [i] + row
    return np.arange(0, n * (K + 1) + 1, K + 1, dtype=np.int64), ind.ravel()


def ring_neighborhoods(n, faces, rings):
    """Vertices within ``rings`` mesh rings of each vertex, centre first.

    Returns
    -------
    nb_ptr : (n+1,), nb_idx : int64
    """
    E = mesh_edges(faces)
    A = sp.csr_matrix((np.ones(2 * len(E)), (np.r_[E[:, 0], E[:, 1]], np.r_[E[:, 1], E[:, 0]])), shape=(n, n))
    A = (A + sp.identity(n, format="csr")).astype(bool).astype(np.float64)
    R = A.copy()
    for _ in range(rings - 1):
        R = (R @ A).astype(bool).astype(np.float64)
    R = sp.csr_matrix(R)
    R.setdiag(0)
    R.eliminate_zeros()
    R.sort_indices()
    sizes = np.diff(R.indptr) + 1
    nb_ptr = np.zeros(n + 1, np.int64)
    np.cumsum(sizes, out=nb_ptr[1:])
    nb_idx = np.empty(nb_ptr[-1], np.int64)
    nb_idx[nb_ptr[:-1]] = np.arange(n)
    mask = np.ones(nb_ptr[-1], bool)
    mask[nb_ptr[:-1]] = False
    nb_idx[mask] = R.indices
    return nb_ptr, nb_idx


def check_connected(n, nb_ptr, nb_idx, how):
    """Raise DataError when the neighborhoods split the points into pieces (each would deform on its own)."""
    rows = np.repeat(np.arange(n), np.diff(nb_ptr))
    A = sp.csr_matrix((np.ones(nb_idx.size), (rows, nb_idx)), shape=(n, n))
    count, _, sizes = components(A + A.T)
    if count > 1:
        raise DataError(
            f"the neighborhoods ({how}) split the input into pieces, {describe_components(sizes)}, "
            f"which would move independently; raise neighborhoods.K, or use neighborhoods.rings on a "
            f"mesh"
        )


def handle_neighborhoods(rest, max_all=None, near=None, far=None, anchors=None, seed=0):
    """Virtual neighborhoods N(h) of the handles (handle-local indices, centre first).

    All other handles while there are at most ``max_all`` of them.  Beyond,
    each handle gets its ``near`` nearest handles plus ``far`` handles drawn
    (seeded) from a spread pool of ``anchors`` handles (farthest-point
    sample): "the K nearest handles" alone leaves clusters of handles that
    each move rigidly untied to each other, and the shape collapses; drawing
    the far ones per handle keeps every anchor in few neighborhoods, so the
    rows of Q stay short.

    Parameters
    ----------
    rest : (h, 3) rest positions of the handles

    Returns
    -------
    list of h int64 arrays
    """
    max_all = MAX_ALL_HANDLES if max_all is None else max_all
    near = HANDLE_NEAR if near is None else near
    far = HANDLE_FAR if far is None else far
    anchors = HANDLE_ANCHORS if anchors is None else anchors
    h = rest.shape[0]
    if h <= max_all:
        everyone = np.arange(h)
        return [np.r_[i, np.delete(everyone, i)] for i in range(h)]
    start = int(np.argmax(np.linalg.norm(rest - rest.mean(axis=0), axis=1)))
    pool = farthest_point_sample(rest, min(anchors, h), start=start)
    rng = np.random.default_rng(seed)
    draw = np.argsort(rng.random((h, pool.size)), axis=1)[:, : min(far, pool.size)]
    _, ind = cKDTree(rest).query(rest, k=min(near + 1, h))
    rows = np.concatenate([ind.reshape(h, -1), pool[draw]], axis=1)
    # centre first, then the other members once each
    rows = np.where(rows == np.arange(h)[:, None], -1, rows)
    rows.sort(axis=1)
    keep = np.ones(rows.shape, bool)
    keep[:, 1:] = rows[:, 1:] != rows[:, :-1]
    keep &= rows >= 0
    return [np.r_[i, r[k]] for i, (r, k) in enumerate(zip(rows, keep))]
