"""Lowest eigenvectors of Q (paper §2.6) and the metric rescale (docs/design.md)."""

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .errors import ParameterError, SolverError
from .limits import FACTORIZATIONS, MAX_SEED  # noqa: F401 (MAX_SEED: the seeds of the start vectors)
from .native import call_interruptibly

#: shift sigma = SHIFT * mean(diag Q); -1e-8 needed 21 solves where -1e-6 needed 72
SHIFT = -1e-8
#: shift of the normalized problem Q v = lambda N v, relative to mean(diag Q) / mean(diag N)
SHIFT_NORMALIZED = -1e-8


def fix_signs(V):
    """Flip each column so that its entry of largest magnitude is positive.

    Parameters
    ----------
    V : (n, m) array

    Returns
    -------
    (n, m) array, a deterministic sign convention for eigenvectors.
    """
    V = np.array(V, dtype=float, copy=True)
    big = np.argmax(np.abs(V), axis=0)
    signs = np.sign(V[big, np.arange(V.shape[1])])
    signs[signs == 0] = 1.0
    return V * signs


def superlu_factor(A):
    """Sparse LU of an SPD matrix, in SuperLU's symmetric mode (docs/design.md, Solve)."""
    return call_interruptibly(
        spla.splu, sp.csc_matrix(A), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True)
    )


#: CHOLMOD's fill-reducing ordering.  Measured on Q of the 200k clean roll (default k and K: 10.3 M
#: nonzeros), one factorization each: CHOLMOD's default (AMD, then METIS when the fill is large) 18.3 s,
#: AMD 17.3 s (factor 65.4 M nonzeros), METIS 16.8 s (54.9 M, the default's choice), NESDIS 16.6 s
#: (54.8 M), 'best' (all three) 36.4 s; repeated, alternating: METIS 12.7 / 13.0 s, default 13.2 / 14.4 s.
#: METIS gives the default's factor without trying AMD first.  On OpenBLAS (``make install-fast``) instead of
#: Debian's reference BLAS the numeric part is 5x faster and the ordering weighs more: Q - sigma N of the 1M
#: roll (51.5 M nonzeros), analysis + factorization, METIS 26.2 + 19.2 s (347.8 M nonzeros in the factor),
#: AMD 6.6 + 25.2 s (447.2 M).  METIS is kept: 29% less factor memory, and 29% fewer flops in each of the
#: eigensolver's ~20 solves, for 14 s more analysis (on the reference BLAS it is the faster of the two).
CHOLMOD_ORDERING = "metis"


def cholmod_available():
    """True when scikit-sparse's CHOLMOD imports (the fast path; optional)."""
    try:
        import sksparse.cholmod  # noqa: F401
    except ImportError:
        return False
    return True


def factorize(A, method="auto", symbolic=None, ordering=None):
    """A solve function x -> A^{-1} x for a sparse SPD matrix.

    ``auto`` takes CHOLMOD (supernodal Cholesky, scikit-sparse) when it imports,
    else SuperLU in symmetric mode; both are exact direct solvers.  ``symbolic``,
    a dict the caller keeps, holds CHOLMOD's symbolic analysis (the fill-reducing
    ordering, the supernodes) of the last matrix; a matrix with the same sparsity
    pattern reuses it and pays only the numeric factorization.  ``ordering``:
    CHOLMOD's fill-reducing ordering (default :data:`CHOLMOD_ORDERING`).

    Returns
    -------
    solve : callable, method : str (the one used)
    """
    if method not in FACTORIZATIONS:
        raise SolverError(f"solve.method must be one of {', '.join(FACTORIZATIONS)}, got '{method}'")
    if method == "cholmod" and not cholmod_available():
        raise SolverError(
            "solve.method = cholmod needs scikit-sparse (pip install scikit-sparse, over the "
            "system's SuiteSparse headers, e.g. Debian's libsuitesparse-dev); or use superlu"
        )
    if method in ("auto", "cholmod") and cholmod_available():
        from sksparse.cholmod import CholmodError, CholmodNotPositiveDefiniteError, cholesky

        ordering = CHOLMOD_ORDERING if ordering is None else ordering
        try:
            if symbolic is not None:
                A = sp.csc_matrix(A)
                analysis = _reanalyzed(A, symbolic, ordering)
                return call_interruptibly(analysis.cholesky, A, holds_gil=True), "cholmod"
            try:
                factor = call_interruptibly(
                    cholesky, sp.csc_matrix(A), mode="supernodal", ordering_method=ordering, holds_gil=True
                )
            except CholmodNotPositiveDefiniteError:
                raise
            except CholmodError:  # a CHOLMOD built without METIS: its default ordering
                factor = call_interruptibly(cholesky, sp.csc_matrix(A), mode="supernodal", holds_gil=True)
            return factor, "cholmod"
        except CholmodNotPositiveDefiniteError:
            if method == "cholmod":
                raise SolverError("CHOLMOD found Q - sigma I not positive definite") from None
    lu = superlu_factor(A)
    return lu.solve, "superlu"


def untied_neighborhoods():
    """The error when the neighborhoods split the points into pieces no neighborhood ties together.

    The local variance form N then vanishes on more than the constants (its
    grounded form is singular), and the embedding is not determined.
    """
    return ParameterError(
        "the geodesic neighborhoods do not overlap enough to tie every point to the others, "
        "so the embedding is not determined; raise {neighborhoods.K}"
    )


def _reanalyzed(A, symbolic, ordering=CHOLMOD_ORDERING):
    """CHOLMOD's symbolic analysis of csc A: the one in ``symbolic`` when A has its pattern, else a new one."""
    from sksparse.cholmod import CholmodError, analyze

    pattern = symbolic.get("pattern")
    if (
        pattern is None
        or pattern[0].shape != A.indptr.shape
        or pattern[1].shape != A.indices.shape
        or not np.array_equal(pattern[0], A.indptr)
        or not np.array_equal(pattern[1], A.indices)
    ):
        try:
            analysis = call_interruptibly(analyze, A, mode="supernodal", ordering_method=ordering, holds_gil=True)
        except CholmodError:  # a CHOLMOD built without METIS: its default ordering
            analysis = call_interruptibly(analyze, A, mode="supernodal", holds_gil=True)
        symbolic.update(pattern=(A.indptr.copy(), A.indices.copy()), analysis=analysis)
    return symbolic["analysis"]


def default_shift(Q, intrinsic_dim=2, normalization=None):
    """Shift sigma < 0 for shift-invert: close enough to 0 to separate the lowest modes.

    With ``intrinsic_dim=None`` the shift is SHIFT mean(diag Q), not scaled
    with n (the deformation's Q, whose low modes are the affine maps at any n).

    Shift-invert converges at the rate (lambda_m - sigma) / (lambda_{m+1} - sigma);
    a shift much deeper than the wanted eigenvalues makes that ratio ~1.  For a
    d-manifold sampled at spacing h ~ n^(-1/d), Q's low eigenvalues scale like
    h^4 ~ n^(-4/d) (a fourth-order operator), so the shift follows them:
    sigma = -1e-8 mean(diag Q) (5e4 / n)^(4/d) below 5e4 points (docs/design.md:
    -1e-8 took 21 solves at 50k where -1e-6 took 72; at 200k the fixed -1e-8
    took 37 and at 1M it stalled), never closer to 0 than 1e-13 mean(diag Q).

    With a ``normalization`` N (a second-order form such as the local
    variance), the lowest eigenvalues of Q v = lambda N v are those of the
    affine functions, about the squared local error floor, whatever n: the
    shift is SHIFT_NORMALIZED mean(diag Q) / mean(diag N).
    """
    n = Q.shape[0]
    scale = float(np.mean(Q.diagonal()))
    if scale <= 0:
        return -1e-12
    if normalization is not None:
        return SHIFT_NORMALIZED * scale / max(float(np.mean(normalization.diagonal())), 1e-300)
    if intrinsic_dim is None:
        return SHIFT * scale
    rel = SHIFT * min(1.0, (5e4 / n) ** (4.0 / max(intrinsic_dim, 1)))
    return min(rel, -1e-13) * scale


def factorize_shifted(Q, sigma, method="auto", symbolic=None, ordering=None):
    """:func:`factorize` of Q - sigma I: (solve, method used)."""
    return factorize(Q - sigma * sp.identity(Q.shape[0], format="csr"), method, symbolic, ordering)


def lowest_eigenvectors(
    Q, m, seed=0, tol=0.0, maxiter=None, v0=None, method="auto", intrinsic_dim=None, progress=None, normalization=None
):
    """The m lowest non-constant eigenpairs of the SPSD matrix Q (or of Q v = lambda N v).

    Shift-invert Lanczos (ARPACK) on a sparse factorization of Q - sigma N with
    sigma slightly negative (N = I, or the given ``normalization``).  The
    constant vector (Q 1 = 0) is deflated by projecting it out of the operator
    and of the start vector, so it is never returned.

    Parameters
    ----------
    Q : (n, n) sparse SPSD matrix
    m : int
        Number of eigenpairs wanted (d for an embedding).
    seed : int
        Seed of the start vector (deterministic output).
    tol : float
        ARPACK relative tolerance (0 = machine precision).
    v0 : (n,) array, optional
        Start vector (e.g. a previous solution); seeded random otherwise.
    method : {'auto', 'cholmod', 'superlu'}
        Sparse factorization of Q - sigma I (:func:`factorize`).
    intrinsic_dim : int, optional
        Dimension of the manifold behind Q (sets the shift, :func:`default_shift`);
        defaults to m (the embedding dimension is what matters).
    progress : callable, optional
        ``progress(event, value)``: ('factorized', method) once the factorization
        is done, then ('solves', count) after each factor solve.
    normalization : (n, n) sparse SPSD matrix, optional
        N of the generalized problem Q v = lambda N v, whose only null vectors
        are the constants (e.g. :func:`sakecli.core.assemble.local_variance_form`
        of a connected graph); the vectors are then N-orthonormal.

    Returns
    -------
    values : (m,) ascending eigenvalues
    vectors : (n, m) orthonormal (N-orthonormal) eigenvectors, sign-fixed (:func:`fix_signs`)
    info : dict with the shift, the number of factor solves and the factorization used
    """
    n = Q.shape[0]
    if m + 1 >= n:
        raise SolverError(f"cannot compute {m} eigenvectors of a {n} x {n} matrix; give more points.")
    if n <= DENSE_MAX:
        return _dense_lowest(Q, m, normalization)
    sigma = default_shift(Q, intrinsic_dim or m, normalization)
    if v0 is None:
        v0 = np.random.default_rng(seed).standard_normal(n)
    v0 = np.asarray(v0, float) - np.mean(v0)
    ncv = min(n - 1, max(2 * m + 1, 20))
    # attempts: as asked, then a wider Krylov space with more restarts and a larger shift
    # (the restarts are bounded: a hopeless problem, e.g. K too small for the affine kernel, ends in the
    # dense fallback or a clear error instead of hundreds of thousands of factor solves)
    attempts = [
        (sigma, ncv, maxiter or MAX_RESTARTS, method),
        (100 * sigma, min(n - 1, 2 * ncv), MAX_RESTARTS, "superlu"),
    ]
    failure = None
    for shift, width, iters, how in attempts:
        try:
            values, vectors, info = _shift_invert(Q, m, shift, width, iters, how, v0, tol, progress, normalization)
            order = np.argsort(values)
            values, vectors = values[order], vectors[:, order]
            _require_eigenpairs(Q, normalization, values, vectors)
            info["attempts"] = attempts.index((shift, width, iters, how)) + 1
            return values, fix_signs(vectors), info
        except (spla.ArpackNoConvergence, spla.ArpackError, RuntimeError, SolverError) as exc:
            failure = exc
    if n <= DENSE_FALLBACK_MAX:
        return _dense_lowest(Q, m, normalization)
    raise SolverError(
        f"the eigensolver did not converge ({failure}); try a larger neighborhoods.K, "
        f"solve.tol > 0, or check the data for near-duplicate points"
    ) from failure


#: ARPACK restarts per attempt (21 factor solves and no restart are typical)
MAX_RESTARTS = 100

#: up to this many points the eigenproblem is solved densely, never by Lanczos: when the Krylov space
#: nears the whole space (a 15-point component with ncv = 14), ARPACK restarts from a random vector of
#: its own whose seed carries over between calls, so two identical calls could differ (and its second
#: attempt returned negative eigenvalues of the SPSD Q); dense LAPACK is exact, deterministic and
#: takes under a second here
DENSE_MAX = 1000

#: below this many points a dense eigensolve is the last resort
DENSE_FALLBACK_MAX = 4000

#: accepted Lanczos eigenpairs: ||Q v - lambda N v|| <= EIGEN_RESIDUAL (||Q|| + |lambda| ||N||) ||v||,
#: and lambda >= -EIGEN_RESIDUAL ||Q|| / ||N|| (Q and N are SPSD)
EIGEN_RESIDUAL = 1e-6


def _require_eigenpairs(Q, N, values, vectors):
    """Raise SolverError unless (values, vectors) are eigenpairs of Q v = lambda N v (N = I when None).

    Lanczos can return spurious pairs without reporting an error (seen:
    eigenvalues of -0.2 for an SPSD Q, vectors of norm 5e6); this test makes
    such an answer a failed attempt instead of an embedding.
    """
    norm_q = float(abs(Q).sum(axis=1).max())
    norm_n = 1.0 if N is None else float(abs(N).sum(axis=1).max())
    NV = vectors if N is None else N @ vectors
    residual = np.linalg.norm(Q @ vectors - NV * values, axis=0)
    allowed = EIGEN_RESIDUAL * (norm_q + np.abs(values) * norm_n) * np.linalg.norm(vectors, axis=0)
    if (
        not np.all(np.isfinite(values))
        or np.any(residual > allowed)
        or values.min() < -EIGEN_RESIDUAL * norm_q / norm_n
    ):
        raise SolverError(
            f"the Lanczos eigenpairs failed their residual test (largest residual "
            f"{float(np.max(residual / np.maximum(allowed, 1e-300))):.2g} x allowed, lowest "
            f"eigenvalue {float(values.min()):.3g})"
        )


def _zero_sum_reflector(n):
    """The Householder reflector H (n, n) with H 1 = -sqrt(n) e_0, as u: H = I - 2 u u^T / u^T u.

    H's columns 1..n-1 are an orthonormal basis of the vectors with zero sum.
    """
    u = np.ones(n)
    u[0] += np.sqrt(n)
    return u


def _reflect_both_sides(A, u):
    """H A H for the reflector of u (A dense symmetric (n, n)), in O(n^2)."""
    c = 2.0 / (u @ u)
    Au = A @ u
    return A - c * (np.outer(u, Au) + np.outer(Au, u)) + (c * c * (u @ Au)) * np.outer(u, u)


def _dense_lowest(Q, m, normalization=None):
    """The m lowest eigenpairs of Q (or Q v = lambda N v) on the complement of the constants, densely."""
    import scipy.linalg

    n = Q.shape[0]
    # in the basis H[:, 1:] of the vectors with zero sum the constant is never a candidate
    u = _zero_sum_reflector(n)
    dense = (lambda M: M.toarray()) if sp.issparse(Q) else np.asarray
    A = _reflect_both_sides(dense(Q).astype(float), u)[1:, 1:]
    B = None if normalization is None else _reflect_both_sides(dense(normalization).astype(float), u)[1:, 1:]
    try:
        w, W = scipy.linalg.eigh(A, B, subset_by_index=[0, m - 1])
    except np.linalg.LinAlgError as exc:
        if B is not None and "positive definite" in str(exc):
            # N vanishes on more than the constants: pieces of the points that no neighborhood ties together
            raise untied_neighborhoods() from None
        raise SolverError(f"the dense eigensolver failed: {exc}") from None
    V = np.vstack([np.zeros((1, m)), W])
    V -= np.outer(u, (2.0 / (u @ u)) * (u @ V))
    return w, fix_signs(V), {"sigma": 0.0, "n_solves": 0, "method": "dense", "attempts": 0}


def grounded(A):
    """A + c e_0 e_0^T, c = mean(diag A): definite when A is SPSD with the constants as its only null vectors.

    For b with zero sum, x = (A + c e_0 e_0^T)^{-1} b solves A x = b exactly:
    1^T A = 0 forces x_0 = 1^T b / c = 0.  A tiny multiple of I would do the
    same only approximately, and leaves the factorization so close to
    singular that CHOLMOD's positive-definiteness test fails at large n.
    """
    A = sp.csc_matrix(A, copy=True)  # the factorizations take CSC; A is symmetric, so this is A itself
    A.sum_duplicates()
    c = max(float(np.mean(A.diagonal())), 1e-300)
    start, stop = A.indptr[0], A.indptr[1]
    at = start + np.flatnonzero(A.indices[start:stop] == 0)
    if at.size:
        A.data[at[0]] += c
    else:  # no stored (0, 0) entry
        A = (A + sp.csc_matrix(([c], ([0], [0])), shape=A.shape)).tocsc()
    return A


def _shift_invert(Q, m, sigma, ncv, maxiter, method, v0, tol, progress=None, normalization=None):
    """ARPACK shift-invert Lanczos on the factorization of Q - sigma N, constant deflated."""
    n = Q.shape[0]
    if normalization is None:
        solve, used = factorize_shifted(Q, sigma, method)
    else:  # Q - sigma N is singular on the constants, which are deflated anyway
        solve, used = factorize(grounded(Q - sigma * normalization), method)
    if progress is not None:
        progress("factorized", used)
    count = [0]

    def deflate(x):
        return x - x.mean(axis=0)

    def apply_inverse(x):
        count[0] += 1
        if progress is not None:
            progress("solves", count[0])
        return deflate(solve(deflate(np.asarray(x, float))))

    op = spla.LinearOperator((n, n), matvec=apply_inverse, dtype=float)
    values, vectors = spla.eigsh(
        Q, k=m, M=normalization, sigma=sigma, which="LM", OPinv=op, v0=v0, tol=tol, ncv=ncv, maxiter=maxiter
    )
    return values, vectors, {"sigma": sigma, "n_solves": count[0], "method": used}


def _pair_features(dZ):
    """Rows phi with phi . vech(M) = dz^T M dz for symmetric M (off-diagonals doubled)."""
    m = dZ.shape[-1]
    iu, ju = np.triu_indices(m)
    scale = np.where(iu == ju, 1.0, 2.0)
    return dZ[..., iu] * dZ[..., ju] * scale


#: pairs shorter than this fraction of the median squared length are left out of the relative fit
SHORT_PAIR_FRACTION = 0.05


def _accumulate(AtA, Atb, dZ, len2):
    """Add the relative least-squares rows (phi(dz) / |dy|^2 . vech(M) = 1) of some pairs.

    Pairs much shorter than the median are left out: their relative residual
    is dominated by whatever the local coordinates miss (e.g. the width of a
    band embedded in 1-D, where |dy| ~ 0 across the band made the 1-D scale
    collapse by a factor 5000).
    """
    ok = len2 > SHORT_PAIR_FRACTION * np.median(len2)
    A = _pair_features(dZ[ok]) / len2[ok][:, None]
    AtA += A.T @ A
    Atb += A.sum(axis=0)
    return int(ok.sum())


def _solve_psd(AtA, Atb, count, m):
    """vech solution -> symmetric PSD M (negative eigenvalues clipped) and the RMS relative misfit."""
    vech = np.linalg.lstsq(AtA, Atb, rcond=None)[0]
    M = np.zeros((m, m))
    iu, ju = np.triu_indices(m)
    M[iu, ju] = vech
    M[ju, iu] = vech
    w, V = np.linalg.eigh(M)
    M = (V * np.maximum(w, 0.0)) @ V.T
    sq = vech @ AtA @ vech - 2 * vech @ Atb + count
    return M, float(np.sqrt(max(sq, 0.0) / max(count, 1)))


def fit_metric(Z, index, Y, chunk=65536):
    """Least-squares metric M (m x m, symmetric PSD) with dz^T M dz ~ |dy|^2.

    The pairs are every centre-neighbour pair (i, j) of every neighborhood,
    dz = z_j - z_i and dy = y_j - y_i from the local MDS coordinates.  Each pair
    is weighted by 1/|dy|^2 (a relative fit), so short and long pairs count
    alike.  Normal equations are accumulated in chunks.

    Parameters
    ----------
    Z : (n, m) embedding coordinates
    index : (n, K+1) neighborhoods, centre first
    Y : (n, K+1, d) local coordinates

    Returns
    -------
    M : (m, m) symmetric PSD matrix
    residual : float, RMS relative error of the fitted squared lengths
    """
    n, m = Z.shape
    p = m * (m + 1) // 2
    AtA, Atb, count = np.zeros((p, p)), np.zeros(p), 0
    for start in range(0, n, chunk):
        idx = index[start : start + chunk]
        dy2 = np.sum((Y[start : start + chunk, 1:] - Y[start : start + chunk, :1]) ** 2, axis=-1)
        count += _accumulate(AtA, Atb, Z[idx[:, 1:]] - Z[idx[:, :1]], dy2)
    return _solve_psd(AtA, Atb, count, m)


def fit_metric_edges(Z, knn_indices, knn_distances, chunk=65536):
    """Least-squares metric M (m x m) with dz^T M dz ~ |x_j - x_i|^2 over the kNN edges.

    Graph edges are the shortest, most reliable lengths of the data (a chord
    differs from the geodesic by a factor 1 + kappa^2 l^2 / 24), so the final
    scale is fitted on them: on the clean Swiss roll (n = 2000) this brought
    rigid_error from 1.8e-3 to 6.9e-4 at (10,10) (affine_error 5.2e-4) and from
    2.2e-3 to 1.1e-3 at (12,12) (affine_error 9.1e-4), where the local-MDS
    lengths, shrunk by curvature, gave more.

    Parameters
    ----------
    Z : (n, m) embedding coordinates
    knn_indices, knn_distances : (n, k)

    Returns
    -------
    M : (m, m), residual : float
    """
    n, m = Z.shape
    p = m * (m + 1) // 2
    AtA, Atb, count = np.zeros((p, p)), np.zeros(p), 0
    for start in range(0, n, chunk):
        idx = knn_indices[start : start + chunk]
        rows = np.arange(start, start + idx.shape[0])[:, None]
        count += _accumulate(AtA, Atb, Z[idx] - Z[rows], knn_distances[start : start + chunk] ** 2)
    return _solve_psd(AtA, Atb, count, m)


def metric_map(Z, M, d):
    """Coordinates W = Z V_d Lambda_d^(1/2) in which squared lengths are dz^T M dz.

    M = V Lambda V^T; keeping its top d directions gives the d-dimensional map
    whose Euclidean metric best matches M.  W is centred and rotated to its
    principal axes (sign-fixed), a deterministic frame.

    Returns
    -------
    W : (n, d)
    """
    w, V = np.linalg.eigh(M)
    w, V = w[::-1][:d], V[:, ::-1][:, :d]
    W = (Z - Z.mean(axis=0)) @ (V * np.sqrt(np.maximum(w, 0.0)))
    return principal_axes(W)


def select_embedding(V, index, Y, d, rescale=True, edges=None):
    """The d-dimensional map of the modes V whose metric best matches the local lengths.

    Fits an m x m PSD metric M over all m columns of V (:func:`fit_metric`) and
    keeps its top d directions.  With ``rescale`` the output has true lengths:
    a d x d metric refitted on the chosen subspace, over the kNN ``edges``
    (``(knn_indices, knn_distances)``, :func:`fit_metric_edges`) when given,
    else over the local pairs; without, the same subspace with unit-variance
    orthogonal coordinates.

    Parameters
    ----------
    V : (n, m) modes (scaled eigenvectors)
    index : (n, K+1) neighborhoods
    Y : (n, K+1, d) local coordinates
    d : int

    Returns
    -------
    Z : (n, d), M : (m, m) the selection metric, residual : float its RMS relative misfit
    """
    M, residual = fit_metric(V, index, Y)
    if rescale and edges is None and V.shape[1] == d:
        return metric_map(V, M, d), M, residual  # the refit below would find M again, rotated
    _, vecs = np.linalg.eigh(M)
    W = principal_axes(V @ vecs[:, ::-1][:, :d])
    if not rescale:
        return W / np.sqrt(np.mean(W * W, axis=0)), M, residual
    M2, _ = fit_metric_edges(W, *edges) if edges is not None else fit_metric(W, index, Y)
    return metric_map(W, M2, d), M, residual


def principal_axes(W):
    """Centre W and rotate it to its principal axes, signs fixed."""
    W = W - W.mean(axis=0)
    _, V = np.linalg.eigh(W.T @ W)
    return fix_signs(W @ V[:, ::-1])


def relative_position_error(Z, index, basis):
    """Per-point ||L_i S_i Z||_F / ||E_i(Z)||_F (paper Fig. 9, right).

    With dZ = [z_j - z_i] the neighborhood's edges in the embedding,
    ||L_i S_i Z||^2 = ||dZ||^2 - ||U_i^T dZ||^2.

    Returns
    -------
    (n,) array
    """
    dZ = Z[index[:, 1:]] - Z[index[:, :1]]
    total = np.sum(dZ * dZ, axis=(1, 2))
    kept = np.sum(np.matmul(np.swapaxes(basis, 1, 2), dZ) ** 2, axis=(1, 2))
    return np.sqrt(np.maximum(total - kept, 0.0) / np.maximum(total, 1e-300))
