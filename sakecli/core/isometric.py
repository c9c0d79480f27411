"""Isometric finish: align the embedding to the local unfoldings, point by point.

The spectral solution is right up to a smooth, nearly affine distortion; the
local unfoldings Y_i (local MDS of the corrected geodesic distances) carry
the true lengths.  A local-global alignment (as in as-rigid-as-possible
deformation) minimizes

    E(Z, R) = sum_i sum_{j in N(i)} |z_j - z_i - R_i (y_j - y_i)|^2,  R_i in O(d),

alternating the best rotation of every neighborhood (orthogonal Procrustes,
one d x d SVD each) with a global least-squares solve whose matrix is the
local variance form N of :func:`sakecli.core.assemble.local_variance_form`,
factorized once, the sweeps accelerated by Anderson mixing
(:class:`AndersonMixer`).  Started from the spectral solution it keeps its
global layout and gives every neighborhood its unfolded lengths.
"""

import numpy as np
import scipy.sparse as sp

from .errors import SolverError
from .solve import factorize, grounded, untied_neighborhoods

#: alignment sweeps at most (each: n small SVDs, one factor solve with d right-hand sides), Anderson-mixed
#: (:class:`AndersonMixer`).  The sweeps converge slowly along the soft, nearly affine modes, more slowly
#: the more points: measured on clean rolls, affine_error after 6 sweeps / at convergence (ALIGN_TOL), with
#: the sweeps it took: n = 2000 4.7e-4 / 2.5e-4 (20), 20,000 1.4e-4 / 2.4e-5 (20), 50,000 landmarks of a 1M
#: roll 7.7e-5 / 9.4e-6 (21) and 9.5e-5 / 9.4e-6 (21, after a plateau of 8 sweeps at 8.4e-5).  The
#: earlier cap of 6 sweeps (measured at n = 2000 only) stopped every solve from 20,000 points on far
#: from its answer.
ALIGN_ITERATIONS = 40
#: stop when a plain sweep moves Z by less than this, relative to its size: the fixed-point residual
#: |g(Z) - Z| / |g(Z)|, not the mixed step, which can stall on a plateau while the residual does not
#: (the plateau above: mixed steps 2.5e-7 - 4.4e-7, residual 1.7e-6, then 8.4e-5 -> 1.4e-5 in 4 sweeps)
ALIGN_TOL = 2e-7
#: neighborhoods per batch of the local step
ALIGN_CHUNK = 65536
#: past steps mixed by Anderson acceleration (:class:`AndersonMixer`)
ANDERSON_MEMORY = 3


def best_rotations(dY, dZ):
    """R_i in O(d) minimizing |dY_i R_i - dZ_i|_F for a stack of neighborhoods.

    Parameters
    ----------
    dY, dZ : (c, K, d) edges (member - centre) of the local coordinates and of the embedding

    Returns
    -------
    (c, d, d) orthogonal matrices
    """
    M = np.matmul(np.swapaxes(dY, 1, 2), dZ)
    if M.shape[1:] == (2, 2):
        return _best_rotations_2d(M)
    U, _, Vt = np.linalg.svd(M)
    return U @ Vt


def _best_rotations_2d(M):
    """argmax over O(2) of trace(R^T M) in closed form (a rotation by atan2, or a reflection), for (c, 2, 2) M."""
    p, q, r, s = M[:, 0, 0], M[:, 0, 1], M[:, 1, 0], M[:, 1, 1]
    rot_c, rot_s = p + s, q - r  # R = [[c, s], [-s, c]] / |.| maximizes the trace among rotations
    ref_c, ref_s = p - s, q + r  # R = [[c, s], [s, -c]] / |.| among reflections
    rot_n, ref_n = np.hypot(rot_c, rot_s), np.hypot(ref_c, ref_s)
    use_rot = rot_n >= ref_n
    c = np.where(use_rot, rot_c / np.maximum(rot_n, 1e-300), ref_c / np.maximum(ref_n, 1e-300))
    t = np.where(use_rot, rot_s / np.maximum(rot_n, 1e-300), ref_s / np.maximum(ref_n, 1e-300))
    R = np.empty_like(M)
    R[:, 0, 0], R[:, 0, 1] = c, t
    R[:, 1, 0] = np.where(use_rot, -t, t)
    R[:, 1, 1] = np.where(use_rot, c, -c)
    return R


def edge_scatter(index):
    """P (n x nK) with (P t)_j = sum of the edge vectors t that end at j (edges ordered like index[:, 1:])."""
    n, m = index.shape
    ends = np.asarray(index[:, 1:]).ravel()
    return sp.csr_matrix((np.ones(ends.size), (ends, np.arange(ends.size))), shape=(n, ends.size))


def factorize_normalization(normalization, method="auto"):
    """A solve function x = N^+ b for right-hand sides with zero column sums (:func:`solve.grounded`).

    A singular grounded N (the dense eigensolver may still pass it, numerically just positive) means
    neighborhoods that do not tie the points together: the error that says so.
    """
    try:
        return factorize(grounded(normalization), method)[0]
    except RuntimeError as exc:  # SuperLU: "exactly singular"; CHOLMOD: not positive definite (a SolverError)
        if isinstance(exc, SolverError) or "singular" in str(exc):
            raise untied_neighborhoods() from None
        raise


def align_to_local(Z, index, Y, normalization, iterations=ALIGN_ITERATIONS, method="auto", tol=ALIGN_TOL, solve=None):
    """Local-global alignment of Z to the local coordinates Y (module docstring).

    Parameters
    ----------
    Z : (n, d) starting embedding (the spectral solution at true scale)
    index : (n, K+1) neighborhoods, centre first
    Y : (n, K+1, d) local coordinates
    normalization : (n, n) sparse, the local variance form N of ``index``
    iterations : int, at most this many sweeps
    tol : float, stop when a plain sweep moves Z by less than this, relative (:data:`ALIGN_TOL`)
    method : sparse factorization (:func:`sakecli.core.solve.factorize`)
    solve : callable, optional, :func:`factorize_normalization` of ``normalization`` when already made

    Returns
    -------
    Z : (n, d) aligned, centred
    info : dict with sweeps, energy (E / sum |dy|^2 after the last sweep), residual (the last sweep's
        relative move)
    """
    n, d = Z.shape
    if solve is None:
        solve = factorize_normalization(normalization, method)
    scatter = edge_scatter(index)
    total = float(np.sum((Y[:, 1:] - Y[:, :1]) ** 2))
    Z = np.array(Z, float) - np.mean(Z, axis=0)
    mixer = AndersonMixer(ANDERSON_MEMORY)
    sweeps, energy, residual = 0, float("nan"), float("nan")
    for sweeps in range(1, iterations + 1):  # noqa: B007 (the count is returned)
        swept, energy = _sweep(Z, index, Y, scatter, solve)
        residual = np.linalg.norm(swept - Z) / max(np.linalg.norm(swept), 1e-300)
        Z = mixer.next(Z, swept)
        if residual < tol:
            break
    return Z, {"sweeps": sweeps, "energy": energy / max(total, 1e-300), "residual": float(residual)}


def _sweep(Z, index, Y, scatter, solve):
    """One local-global sweep from Z: best rotations, then the global solve. Returns (Z', E(Z))."""
    n, d = Z.shape
    targets = np.empty((n, index.shape[1] - 1, d))
    energy = 0.0
    for start in range(0, n, ALIGN_CHUNK):
        idx = index[start : start + ALIGN_CHUNK]
        dY = Y[start : start + ALIGN_CHUNK, 1:] - Y[start : start + ALIGN_CHUNK, :1]
        dZ = Z[idx[:, 1:]] - Z[idx[:, :1]]
        targets[start : start + idx.shape[0]] = np.matmul(dY, best_rotations(dY, dZ))
        energy += float(np.sum((dZ - targets[start : start + idx.shape[0]]) ** 2))
    # normal equations of E in Z: N Z = sum over edges (i -> j) of t at j minus t at i
    rhs = scatter @ targets.reshape(-1, d) - targets.sum(axis=1)
    swept = np.asarray(solve(rhs)).reshape(n, d)
    return swept - swept.mean(axis=0), energy


class AndersonMixer:
    """Anderson acceleration of a fixed-point iteration x <- g(x) (type II, ``memory`` past steps).

    The local-global sweeps converge slowly along soft, nearly isometric modes
    (a 5% lower affine_error per sweep after the energy has settled, on the
    clean roll); mixing the last few steps by least squares reaches in 5
    sweeps what 10 plain sweeps reach (roll n = 2000, (8, 16): 5.4e-4 against
    6.3e-4; n = 50,000: 2.3e-5 either way), and 10 mixed sweeps go further
    (2.6e-4; 1.7e-5).  A step whose residual grows restarts the history.
    """

    def __init__(self, memory):
        self.memory = memory
        self.points, self.residuals = [], []

    def next(self, x, gx):
        """The next iterate from x and g(x) (arrays of one shape)."""
        f = (gx - x).ravel()
        if self.residuals and np.linalg.norm(f) > 2.0 * np.linalg.norm(self.residuals[-1]):
            self.points, self.residuals = [], []  # diverging: plain step, fresh history
        self.points.append(gx.ravel())
        self.residuals.append(f)
        if len(self.residuals) > self.memory + 1:
            self.points.pop(0)
            self.residuals.pop(0)
        if len(self.residuals) < 2:
            return gx
        dF = np.diff(np.array(self.residuals), axis=0).T
        dG = np.diff(np.array(self.points), axis=0).T
        gamma = np.linalg.lstsq(dF, f, rcond=None)[0]
        return (gx.ravel() - dG @ gamma).reshape(gx.shape)
