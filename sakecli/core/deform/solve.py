"""The deformation's eigenvectors (block shift-invert iteration) and their affine fit to the handles (§4.3)."""

import numpy as np

from ..errors import SolverError
from ..solve import default_shift, factorize_shifted


def lowest_block(Q, m, start, seed=0, tol=1e-10, maxiter=100, solve=None, extra=1):
    """The m lowest non-constant eigenpairs of SPSD Q by block shift-invert iteration.

    Subspace iteration on (Q - sigma I)^-1 with Rayleigh-Ritz, the constant
    deflated, started from ``start`` (the undeformed positions are a good
    guess, §4.3) plus ``extra`` random vectors.  Unlike single-vector Lanczos
    it finds repeated eigenvalues (a deformation that leaves the handles
    where they are has a 3-fold zero eigenvalue besides the constant).

    Parameters
    ----------
    Q : (N, N) sparse SPSD
    m : int
    start : (N, s) start block
    tol : float, largest residual ||Q v - lambda v|| / mean(diag Q) of the wanted pairs
    solve : callable x -> (Q - sigma I)^-1 x (a factorization made here if None)

    Returns
    -------
    values : (m,), vectors : (N, m) orthonormal, info : dict (sigma, iterations, n_solves, residual)
    """
    import scipy.linalg as sla

    N = Q.shape[0]
    scale = float(np.mean(Q.diagonal()))
    scale = scale if scale > 0 else 1.0
    sigma = default_shift(Q, intrinsic_dim=None)
    if solve is None:
        solve, _ = factorize_shifted(Q, sigma)
    rng = np.random.default_rng(seed)
    V = np.column_stack([np.asarray(start, float).reshape(N, -1), rng.standard_normal((N, extra))])
    V -= V.mean(axis=0)
    V /= np.linalg.norm(V, axis=0)
    b = V.shape[1]
    solves = 0
    res = np.inf
    for it in range(1, maxiter + 1):  # noqa: B007 (the count is returned)
        W = solve(np.asfortranarray(V))
        solves += b
        W -= W.mean(axis=0)
        W /= np.linalg.norm(W, axis=0)
        QW = Q @ W
        try:
            values, S = sla.eigh(W.T @ QW, W.T @ W)
        except np.linalg.LinAlgError:
            W, _ = np.linalg.qr(W)
            QW = Q @ W
            values, S = np.linalg.eigh(W.T @ QW)
        V, QV = W @ S, QW @ S
        R = QV[:, :m] - V[:, :m] * values[:m]
        res = float(np.max(np.linalg.norm(R, axis=0))) / scale
        if res <= tol:
            break
    else:
        raise SolverError(
            f"the deformation eigensolver did not converge in {maxiter} iterations "
            f"(residual {res:.1e}); check the handles, or raise solve.tol"
        )
    return values[:m], V[:, :m], {"sigma": sigma, "iterations": it, "n_solves": solves, "residual": res}


def affine_fit(vectors, handles, targets):
    """Least-squares 3 x 4 affine map A with A [1, q]_h ~ target_h.

    Parameters
    ----------
    vectors : (N, 3) eigenvectors q2, q3, q4
    handles : (h,), targets : (h, 3)

    Returns
    -------
    Z : (N, 3) = [1, q] A^T, A : (3, 4)
    """
    Pm = np.column_stack([np.ones(vectors.shape[0]), vectors])
    At, *_ = np.linalg.lstsq(Pm[handles], targets, rcond=None)
    return Pm @ At, At.T
