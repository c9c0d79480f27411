"""A self-check of an embedding that needs no ground truth.

Three figures, each with a limit measured on good and failed embeddings:

- local distortion: at every point the least-squares linear map from the
  local unfolding's edges (Y_i) to the output's edges; its singular values
  are 1 for an isometric output.  ``distortion`` is the median over points of
  max |log s| (relative to the median scale, so unscaled outputs are judged
  alike), ``folded`` the fraction of points whose map is near rank-deficient
  (s_min / s_max below FOLD_RATIO): a lost axis makes it ~1, a fold a band.
- foreign neighbours: the fraction of points whose nearest neighbours in the
  output are not all in their geodesic neighborhood: where sheets overlap or
  fold onto each other, far-apart points land side by side.
- the local dimension: the median MDS residual of the local unfoldings; when
  ``dim`` is below the data's dimension a large share of every neighborhood's
  variance is left out.

Measured (n = 2000): on the spectral maps of good embeddings (the rolls of
height 3 to 21, rolled and bent 3-D boxes, the noisy sets of the quality
table) distortion 0.000-0.03, folded 0, foreign 0-0.02; on failures (a lost
height axis, a folded rolled box, dim one below the truth, 6 or 10 modes of
the identity-normalized problem, the roll without the geodesic correction)
distortion 0.07-3.7, folded 0.005-1.0, foreign 0.06-1.0, and the local
residual 0.39-0.66 where dim is too low (good: at most 0.05).  The isometric
finish can hide a failure locally (a folded box: distortion 0.21 before,
0.04 after), so :func:`sakecli.core.steps.step_solve` checks the spectral
map as well as the output.
"""

import numpy as np
from scipy.spatial import cKDTree

#: limits above which an embedding is reported as failed
DISTORTION_LIMIT = 0.1
FOLDED_LIMIT = 0.02
FOREIGN_LIMIT = 0.05
FOLD_RATIO = 0.5
#: median local MDS residual above which dim is taken as below the data's dimension
MDS_RESIDUAL_LIMIT = 0.1
#: selection ambiguity (see :func:`sakecli.core.policy.selection_ambiguity`) above which to warn
AMBIGUITY_LIMIT = 0.5
CHUNK = 65536
#: the prefix of a failure of the spectral map itself, before the isometric finish (a solve reports both)
BEFORE_FINISH = "before the isometric finish, "

#: (figure, limit, message(value, limit)): one row per way an embedding can fail
CHECKS = (
    (
        "distortion",
        DISTORTION_LIMIT,
        lambda v, lim: f"the output distorts the local unfoldings (median distortion {v:.3g} > {lim})",
    ),
    (
        "folded",
        FOLDED_LIMIT,
        lambda v, lim: (
            f"{100 * v:.1f}% of the points have a nearly rank-deficient local map (an axis is lost or the output folds)"
        ),
    ),
    (
        "foreign",
        FOREIGN_LIMIT,
        lambda v, lim: (
            f"{100 * v:.1f}% of the points have output neighbours from outside their geodesic "
            f"neighborhood (the output folds or overlaps itself)"
        ),
    ),
    (
        "local_residual",
        MDS_RESIDUAL_LIMIT,
        lambda v, lim: (
            f"the local unfoldings leave {100 * v:.0f}% of each neighborhood's variance out: the data "
            f"look higher-dimensional than dim"
        ),
    ),
    (
        "ambiguity",
        AMBIGUITY_LIMIT,
        lambda v, lim: f"the embedding subspace is ambiguous (selection ambiguity {v:.2f} > {lim})",
    ),
)


def local_singular_values(Z, index, Y, chunk=CHUNK):
    """Singular values of each neighborhood's least-squares map dY_i A_i ~ dZ_i.

    Parameters
    ----------
    Z : (n, d) embedding
    index : (n, K+1) neighborhoods, centre first
    Y : (n, K+1, d) local coordinates

    Returns
    -------
    (n, d) singular values, descending (0 where the neighborhood's Y is degenerate)
    """
    n, d = Z.shape
    out = np.zeros((n, min(d, Y.shape[2])))
    for start in range(0, n, chunk):
        idx = index[start : start + chunk]
        dY = Y[start : start + chunk, 1:] - Y[start : start + chunk, :1]
        dZ = Z[idx[:, 1:]] - Z[idx[:, :1]]
        YtY = np.matmul(np.swapaxes(dY, 1, 2), dY)
        YtZ = np.matmul(np.swapaxes(dY, 1, 2), dZ)
        ok = np.linalg.matrix_rank(YtY) == YtY.shape[1]
        A = np.zeros_like(YtZ)
        A[ok] = np.linalg.solve(YtY[ok], YtZ[ok])
        out[start : start + idx.shape[0]] = np.linalg.svd(A, compute_uv=False)[:, : out.shape[1]]
    return out


def foreign_fraction(Z, index, q=None):
    """Fraction of points whose q nearest output neighbours are not all members of their neighborhood.

    q defaults to min(10, K // 3): an isometric output keeps each point's
    closest neighbours among its K geodesic neighbours.
    """
    n, m = index.shape
    q = max(1, min(10, (m - 1) // 3)) if q is None else int(q)
    q = min(q, n - 1)
    _, nn = cKDTree(Z).query(Z, q + 1, workers=-1)
    # membership row by row with one flat search: row i's members live in [i * n, (i + 1) * n)
    keys = np.sort(np.asarray(index, np.int64) + np.arange(n)[:, None] * n, axis=1).ravel()
    wanted = np.asarray(nn[:, 1:], np.int64) + np.arange(n)[:, None] * n
    pos = np.minimum(np.searchsorted(keys, wanted.ravel()), keys.size - 1)
    inside = (keys[pos] == wanted.ravel()).reshape(n, q)
    return float(np.mean(~inside.all(axis=1)))


def check_embedding(Z, index, Y, mds_residual=None, ambiguity=None):
    """The self-check figures of an embedding and the list of what failed.

    Parameters
    ----------
    Z : (n, d) embedding
    index : (n, K+1) neighborhoods
    Y : (n, K+1, d) local coordinates
    mds_residual : (n,) per-point local MDS residual, optional
    ambiguity : float, optional, the selection ambiguity

    Returns
    -------
    dict with distortion, folded, foreign, local_residual, ambiguity (floats,
    NaN when not measured), per_point_distortion (n,), failures (list of str)
    """
    s = local_singular_values(Z, index, Y)
    positive = s[:, -1] > 0
    scale = np.exp(np.median(np.mean(np.log(s[positive]), axis=1))) if positive.any() else 1.0
    logs = np.log(np.maximum(s / scale, 1e-12))
    per_point = np.max(np.abs(logs), axis=1)
    ratio = s[:, -1] / np.maximum(s[:, 0], 1e-300)
    figures = {
        "distortion": float(np.median(per_point)),
        "folded": float(np.mean(ratio < FOLD_RATIO)),
        "foreign": foreign_fraction(Z, index),
        "local_residual": float(np.median(mds_residual)) if mds_residual is not None else float("nan"),
        "ambiguity": float(ambiguity) if ambiguity is not None else float("nan"),
    }
    failures = [message(figures[name], limit) for name, limit, message in CHECKS if figures[name] > limit]
    figures["per_point_distortion"] = per_point
    figures["failures"] = failures
    return figures
