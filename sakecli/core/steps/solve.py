"""The solve step (paper §2.6): the lowest eigenvectors of Q, the isometric finish, the self-check, per component."""

import numpy as np

from .. import assemble as _assemble
from .. import isometric as _isometric
from .. import selfcheck as _selfcheck
from .. import solve as _solve
from ..policy import default_modes, selection_ambiguity, spectral_failures_reported, spectral_gap

#: alignment sweeps given to every candidate before the best one is finished
PROBE_SWEEPS = 3


#: spectral gap below which the metric map of all the modes is a candidate beside the first d modes
METRIC_GAP = 30.0


def _probed_candidate(name, modes, index, Y, d, edges, N, solve_N, mds_residual):
    """One candidate of :func:`step_solve`: its spectral map at true scale, the self-check, a short finish."""
    spectral, M, residual = _solve.select_embedding(modes, index, Y, d, True, edges)
    Z, info = _isometric.align_to_local(spectral, index, Y, N, iterations=PROBE_SWEEPS, solve=solve_N)
    return {
        "name": name,
        "spectral": spectral,
        "metric": M,
        "residual": residual,
        "Z": Z,
        "energy": info["energy"],
        "spectral_check": _selfcheck.check_embedding(spectral, index, Y, mds_residual),
    }


def step_solve(
    Q,
    index,
    Y,
    basis,
    d,
    rescale=True,
    seed=0,
    tol=0.0,
    v0=None,
    modes=None,
    edges=None,
    method="auto",
    progress=None,
    mds_residual=None,
    check_spectral=True,
):
    """The embedding from Q: normalized lowest modes, a checked choice among them, the isometric finish.

    1. The ``modes`` (default d + 2) lowest modes of Q v = lambda N v, N the
       local variance form (:func:`assemble.local_variance_form`).  The paper
       takes the lowest eigenvectors of Q itself (N = I); there the quotient of
       an affine function falls with the square of its axis' length, so on
       long, thin manifolds and on 3-manifolds the short axis sorts above
       non-affine modes of the long one and is lost (height-5 roll: affine_error
       0.056 with N = I; the two lowest modes with N: 1.6e-3, spectral gap 106).
       With N every affine function has about the same quotient whatever its
       length.
    2. Candidate maps of the modes: the first d modes, and, where the spectral
       gap lambda_{d+1} / lambda_d is below METRIC_GAP (or the first d modes
       fail the self-check, :mod:`selfcheck`), the d-dimensional map of all the
       modes whose metric best matches the local lengths
       (:func:`solve.select_embedding`).  A small gap means non-affine modes
       sit close to the affine ones and mix into them; the metric map unmixes
       them (gallery S-curve, n = 200, gap 7: affine_error 4.0e-3 against
       3.2e-2).  With a large gap the first d modes are already clean and the
       extra modes can only mix harmonics of a long axis into a thin one, a
       bend no local check sees (measured gaps 59-380 on rolls of aspect 30:1
       to 60:1, residual of the height 0.06-0.14 with the metric map against
       0.01-0.03 without; the metric map also fit the local unfoldings 8%
       better there, so the fit alone cannot decide).
    3. Each candidate gets PROBE_SWEEPS sweeps of the isometric finish
       (:func:`isometric.align_to_local`, local-global alignment to the local
       unfoldings); the one whose output then fits the local unfoldings better
       (lower alignment energy) among those whose spectral map passes the
       self-check is kept and finished.  Then one global metric fit sets the
       final scale: on the local pairs, or on ``edges`` = (indices, lengths)
       when given (exact edge lengths of a precomputed graph, whose local
       unfoldings have no curvature correction).  For points the local pairs
       are the truer scale since the local unfoldings measure arcs, while kNN
       edges are chords (clean roll (10, 20): rigid_error 3.3e-4 from the local
       pairs, 1.1e-3 from the kNN edges; affine_error 3.0e-4).  Without
       ``rescale``: the chosen map in unit-variance principal coordinates.

    ``progress(event, value)`` follows the eigensolver (:func:`solve.lowest_eigenvectors`);
    ``check_spectral`` adds the self-check failures of the chosen spectral map to the output's.

    Returns
    -------
    dict with Z (m, d), eigenvalues (modes,), eigenvectors (m, modes), metric
    (modes, modes), metric_spectrum (modes,), ambiguity (:func:`selection_ambiguity`), metric_residual,
    spectral_gap, selected ('metric' or 'first'), spectral_check and check (:func:`selfcheck.check_embedding`
    of the chosen spectral map and of the output), relative_position_error (m,), n_solves, factorization
    """
    modes = default_modes(d) if modes is None else int(modes)
    modes = max(d, min(modes, Q.shape[0] - 2))
    N = _assemble.local_variance_form(index)
    values, vectors, info = _solve.lowest_eigenvectors(
        Q, modes, seed=seed, tol=tol, v0=v0, method=method, intrinsic_dim=d, progress=progress, normalization=N
    )
    # scale every mode to unit mean square before the metric fit
    V = vectors / np.sqrt(np.maximum(np.mean(vectors * vectors, axis=0), 1e-300))
    gap = spectral_gap(values, d)
    solve_N = _isometric.factorize_normalization(N, method)
    candidates = [_probed_candidate("first", V[:, :d], index, Y, d, edges, N, solve_N, mds_residual)]
    if modes > d and (gap < METRIC_GAP or candidates[0]["spectral_check"]["failures"]):
        candidates.append(_probed_candidate("metric", V, index, Y, d, edges, N, solve_N, mds_residual))
    passing = [c for c in candidates if not c["spectral_check"]["failures"]] or candidates
    best = min(passing, key=lambda c: c["energy"])
    selected, M, residual, spectral_check = best["name"], best["metric"], best["residual"], best["spectral_check"]
    spectrum = np.linalg.eigvalsh(M)[::-1]
    ambiguity = selection_ambiguity(spectrum, d) if selected == "metric" else 0.0
    Z, finish = _isometric.align_to_local(
        best["Z"], index, Y, N, solve=solve_N, iterations=_isometric.ALIGN_ITERATIONS - PROBE_SWEEPS
    )
    if rescale:
        M2, _ = _solve.fit_metric_edges(Z, *edges) if edges is not None else _solve.fit_metric(Z, index, Y)
        Z = _solve.metric_map(Z, M2, d)
    check = _selfcheck.check_embedding(Z, index, Y, mds_residual, ambiguity)
    # a failure of the spectral map is a failure of the output, even where the finish hides it locally
    # (a folded rolled box: distortion 0.21 before the finish, 0.04 after, affine_error 0.11); not for a
    # precomputed graph, whose uncorrected unfoldings leave the spectral map poor (S-curve: distortion
    # 1.44, spectral gap 1.2) and the finish repairs it (affine_error 0.013, Isomap 0.016)
    if check_spectral:
        check["failures"] = check["failures"] + [
            f"before the isometric finish, {f}" for f in spectral_failures_reported(spectral_check)
        ]
    if not rescale:
        Z = _solve.principal_axes(best["spectral"])
        Z = Z / np.sqrt(np.mean(Z * Z, axis=0))
    return {
        "Z": Z,
        "eigenvalues": values,
        "eigenvectors": vectors,
        "metric": M,
        "metric_spectrum": spectrum,
        "ambiguity": ambiguity,
        "metric_residual": residual,
        "spectral_gap": gap,
        "selected": selected,
        "alignment_energy": finish["energy"],
        "spectral_check": spectral_check,
        "check": check,
        "relative_position_error": _solve.relative_position_error(Z, index, basis),
        "n_solves": info["n_solves"],
        "factorization": info["method"],
    }


def check_attrs(check):
    """The self-check of :func:`step_solve` as flat, storable attributes (``check_failures`` a list)."""
    return {
        "check_distortion": check["distortion"],
        "check_folded": check["folded"],
        "check_foreign": check["foreign"],
        "check_local_residual": check["local_residual"],
        "check_failures": list(check["failures"]),
    }


def step_solve_components(Q, index, Y, basis, d, labels, edges=None, mds_residual=None, **kw):
    """:func:`step_solve` on each connected component, laid out side by side along the first axis.

    Neighborhoods never cross components, so Q is block diagonal; each block
    has its own constant null vector and is solved alone, at its own true
    scale.  See :func:`layout_components` for the placement.

    Returns
    -------
    the dict of :func:`step_solve` for the largest component (label 0), with Z,
    relative_position_error covering every point, and ``component_eigenvalues``.
    """
    n_comp = int(labels.max()) + 1 if labels.size else 1
    if n_comp == 1:
        return step_solve(Q, index, Y, basis, d, edges=edges, mds_residual=mds_residual, **kw)
    n = Q.shape[0]
    rpe = np.empty(n)
    distortion = np.empty(n)
    parts, result, eig, failures = [], None, [], []
    for c in range(n_comp):
        rows = np.flatnonzero(labels == c)
        local = np.full(n, -1, np.int64)
        local[rows] = np.arange(rows.size)
        sub_edges = None if edges is None else (local[edges[0][rows]], edges[1][rows])
        res = step_solve(
            Q[rows][:, rows].tocsr(),
            local[index[rows]],
            Y[rows],
            basis[rows],
            d,
            edges=sub_edges,
            mds_residual=None if mds_residual is None else mds_residual[rows],
            **kw,
        )
        parts.append((rows, res["Z"]))
        rpe[rows] = res["relative_position_error"]
        distortion[rows] = res["check"]["per_point_distortion"]
        failures += [f"component {c} ({rows.size} points): {f}" for f in res["check"]["failures"]]
        eig.append(res["eigenvalues"])
        if c == 0:
            result = res
    Z = np.empty((n, d))
    for (rows, _), z in zip(parts, layout_components([z for _, z in parts])):
        Z[rows] = z
    result = dict(result)
    result.update(
        Z=Z,
        relative_position_error=rpe,
        component_eigenvalues=eig,
        check=dict(result["check"], per_point_distortion=distortion, failures=failures),
    )
    return result


#: gap between neighbouring components, as a fraction of the smaller one's largest extent
COMPONENT_GAP = 0.1


def layout_components(parts):
    """Place separately embedded components side by side, each at its own scale.

    Component c + 1 starts right of component c along the first axis, with a
    gap of :data:`COMPONENT_GAP` times the smaller one's largest extent, and
    its leftmost point level with c's rightmost point in the other axes: the
    two are separated by a slab (no overlap) and their distance is the gap.

    Parameters
    ----------
    parts : list of (m_c, d) arrays

    Returns
    -------
    list of (m_c, d) arrays, the moved components
    """
    out = []
    for z in parts:
        z = z - z[np.argmin(z[:, 0])]  # leftmost point at the origin
        if out:
            prev = out[-1]
            right = prev[np.argmax(prev[:, 0])]
            extent = min(float(np.ptp(prev, axis=0).max()), float(np.ptp(z, axis=0).max()))
            gap = COMPONENT_GAP * extent if extent > 0 else 1.0
            z = z + right + np.eye(z.shape[1])[0] * gap
        out.append(z)
    return out
