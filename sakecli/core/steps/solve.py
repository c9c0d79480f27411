"""The solve step (paper §2.6): the lowest eigenvectors of Q, the isometric finish, the self-check, per component."""

import numpy as np

from .. import assemble as _assemble
from .. import denoise as _denoise
from .. import graph as _graph
from .. import isometric as _isometric
from .. import landmarks as _landmarks
from .. import selfcheck as _selfcheck
from .. import solve as _solve
from .. import steps
from .. import transform as _transform
from ..geodesic import rescued_by_geodesic_start
from ..landmarks import landmark_fit
from ..policy import default_modes, selection_ambiguity, spectral_failures_reported, spectral_gap
from ..quality import affine_error, affine_error_chunked, rigid_error, rigid_error_chunked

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
            f"{_selfcheck.BEFORE_FINISH}{f}" for f in spectral_failures_reported(spectral_check)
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


def compute_solve(chain, out, writer=None):
    """The embedding from Q; (datasets, attrs) of the solve schema.

    In landmark mode (``writer`` given) every row is placed from the
    landmark embedding and its rows are written through ``writer`` chunk
    by chunk as they are placed (:meth:`place_from_landmarks`); the attrs
    are returned.
    """
    opts, report = chain.opts, chain.report
    Q = out.assemble.Q
    loc = out.local
    index = out.neighborhoods.index
    labels = out.graph.labels
    v0 = None
    if opts.solve_warm_start and labels.max() == 0:
        v0 = chain.store.warm_start(Q.shape[0])
        if v0 is not None:
            report.log("  eigensolver started from the previous embedding")
    report.log(f"  factorizing Q ({Q.shape[0]} x {Q.shape[0]}, {Q.nnz} nonzeros)")
    precomputed = out.graph.precomputed
    if precomputed:
        res = steps.solve_precomputed(Q, out, opts, report.solver_progress())
    else:
        res = steps.step_solve_components(
            Q,
            index,
            loc.Y,
            loc.basis,
            opts.dim,
            labels,
            rescale=opts.solve_rescale,
            seed=opts.solve_seed,
            tol=opts.solve_tol,
            v0=v0,
            modes=opts.solve_modes,
            method=opts.solve_method,
            progress=report.solver_progress(),
            mds_residual=loc.mds_residual,
        )
        if res["check"]["failures"] and labels.max() == 0:  # failed: the finish from the geodesic start too
            report.log("  self-check failed: finishing from the graph's geodesic distances as well")
            res = rescued_by_geodesic_start(
                res,
                out.graph.proximity_graph,
                index,
                loc.Y,
                loc.basis,
                opts.dim,
                loc.mds_residual,
                opts.solve_rescale,
                opts.solve_method,
                opts.solve_seed,
            )
    failures = res.get("spectral_failures", res["check"]["failures"])  # what the (k, K) retry compares
    attrs = {
        "n_solves": res["n_solves"],
        "factorization": res["factorization"],
        "metric_residual": res["metric_residual"],
        "selection_ambiguity": res["ambiguity"],
        "modes": int(res["eigenvalues"].size),
        "spectral_gap": res["spectral_gap"],
        "selected_modes": res["selected"],
        "mean_mds_residual": float(loc.mds_residual.mean()),
        "mean_relative_position_error": float(res["relative_position_error"].mean()),
        **steps.check_attrs(res["check"]),
        # a precomputed graph is embedded at its own k (its neighbours are the ones stored)
        "suggested_neighbors": chain.suggested_neighbors(out) if failures and not precomputed else [],
        **chain.solve_attrs,
    }
    if precomputed:
        attrs["edge_stretch"] = res["edge_stretch"]
    if "spectral_failures" in res:  # the finish's geodesic start was kept (core/geodesic.py)
        attrs["spectral_failures"] = list(res["spectral_failures"])
        attrs["spectral_distortion"] = float(res["spectral_distortion"])
    spectral = {name: res[name] for name in ("eigenvalues", "eigenvectors", "metric", "metric_spectrum")}
    if writer is not None:
        for name, value in spectral.items():
            writer.put(name, value)
        return {**attrs, **place_from_landmarks(chain, out, res, writer)}
    inverse = out.graph.inverse
    outlier = out.graph.outlier.astype(bool) if out.graph.has("outlier") else np.zeros(inverse.size, bool)
    # input rows that get a coordinate: all unless graph.components: largest (the outliers' by their own)
    rows = np.flatnonzero((inverse >= 0) | outlier)
    embedded = inverse[rows] >= 0
    inverse = inverse[rows]
    datasets = {
        "Z": res["Z"][inverse],
        "input_rows": rows,
        **spectral,
        "mds_residual": loc.mds_residual[inverse],
        "relative_position_error": res["relative_position_error"][inverse],
        "distortion": res["check"]["per_point_distortion"][inverse],
    }
    if not embedded.all():
        apart = rows[~embedded]
        for name in ("Z", "mds_residual", "relative_position_error", "distortion"):
            datasets[name][~embedded] = np.nan
        if (out.graph.outliers or "place") == "place":  # graph.outliers, as the graph step saw it
            placed = place_outliers(chain, out, res["Z"], apart)
            datasets["Z"][~embedded], datasets["mds_residual"][~embedded] = placed["Z"], placed["mds_residual"]
        attrs["n_outliers"] = int(apart.size)
    if chain.truth is not None:
        U = np.asarray(chain.truth)[rows]
        datasets["truth"] = U
        # against the rows the solve embedded (the outliers' truth, if any, is not on the manifold)
        attrs["affine_error"] = affine_error(datasets["Z"][embedded], U[embedded])
        attrs["rigid_error"] = rigid_error(datasets["Z"][embedded], U[embedded])
    if chain.names is not None:
        datasets["names"] = np.asarray(chain.names, dtype="S")[rows]
    return datasets, attrs


def place_outliers(chain, out, Z, rows):
    """The out-of-sample placement (:func:`sakecli.core.transform.transform_points`) of the input ``rows``
    left out as outliers, from the embedding Z of the graph's distinct points, each projected onto the
    fit of its nearest points first (at least :func:`sakecli.core.denoise.min_patch` of them: placed as
    given, the sparse-noise roll's flagged points raised its affine_error from 5.3e-4 to 1.7e-3)."""
    opts = chain.opts
    points = out.graph.points(chain.X)
    return _transform.transform_points(
        chain.X[rows],
        points,
        out.graph.proximity_graph,
        Z,
        _graph.NearestIndex(points, opts.graph_algorithm),
        out.k,
        out.K,
        opts.dim,
        opts.local_correction,
        opts.local_chunk_size,
        smooth=opts.local_smooth,
        patch=max(int(out.graph.placement_patch or 0), _denoise.min_patch(opts.dim)),
    )


def rows_store(chain):
    """Where a distributed engine's workers keep the placed rows themselves (the store's row store, handed in
    by the front end), or None: the rows come back with the tasks."""
    row_store = getattr(chain.store, "row_store", None)
    if row_store is None or not getattr(chain.engine, "writes_rows", False):
        return None
    return row_store()


def place_from_landmarks(chain, out, res, writer):
    """Landmark mode: every input row placed from the landmark solve ``res``, written chunk by chunk.

    Z and mds_residual come from the placement (a landmark row keeps its
    solved coordinate), relative_position_error and distortion are the
    landmark solve's at the landmarks' rows and NaN elsewhere; with ground
    truth its rows and the errors (in chunks, :mod:`sakecli.core.quality`),
    with names theirs.  Nothing of size n is held: each chunk is written as
    it is placed.  Returns the attributes.
    """
    opts, X, rows = chain.opts, chain.X, out.landmark_rows
    n, Z_landmarks = X.shape[0], res["Z"]
    inverse = out.graph.inverse  # the distinct landmark of each landmark row (-1: left out, an outlier)
    solved = inverse >= 0
    on_landmarks = {
        "relative_position_error": np.where(solved, res["relative_position_error"][inverse], np.nan),
        "distortion": np.where(solved, res["check"]["per_point_distortion"][inverse], np.nan),
    }
    layout = {
        "Z": ((n, Z_landmarks.shape[1]), np.float64),
        "input_rows": ((n,), np.int64),
        "mds_residual": ((n,), np.float64),
        "nearest_landmark": ((n,), np.int64),
        **{name: ((n,), np.float64) for name in on_landmarks},
    }
    truth = None if chain.truth is None else chain.truth
    if truth is not None:
        layout["truth"] = ((n,) + tuple(np.shape(truth)[1:]), np.float64)
    names = None if chain.names is None else np.asarray(chain.names, dtype="S")
    if names is not None:
        layout["names"] = ((n,), names.dtype)
    for name, (shape, dtype) in layout.items():
        writer.create(name, shape, dtype)
    writer.put("landmark_rows", rows)
    snapped = [0]

    def sink(start, stop, placed):
        lo, hi = np.searchsorted(rows, [start, stop])
        # the landmark rows of this chunk keep their solved coordinates (a landmark left out as an outlier
        # keeps its placed one)
        here = rows[lo:hi][solved[lo:hi]] - start
        Z = placed["Z"]
        Z[here] = Z_landmarks[inverse[lo:hi][solved[lo:hi]]]
        snapped[0] += int(placed["snapped"].sum()) + int(np.sum(~placed["snapped"][here]))
        chunk = {
            "Z": Z,
            "input_rows": np.arange(start, stop),
            "mds_residual": placed["mds_residual"],
            "nearest_landmark": placed["nearest"],
        }
        for name, values in on_landmarks.items():
            full = np.full(stop - start, np.nan)
            full[here] = values[lo:hi][solved[lo:hi]]
            chunk[name] = full
        if truth is not None:
            chunk["truth"] = np.asarray(truth[start:stop], np.float64)
        if names is not None:
            chunk["names"] = names[start:stop]
        for name in layout:
            writer.append(name, chunk[name])

    fit = landmark_fit(out, X, Z_landmarks, opts)
    where = getattr(chain.engine, "where", "this process")
    chain.report.log(f"  placing {n} points from {rows.size} landmarks ({where})")
    rows_per_chunk = _landmarks.placement_rows(opts.local_chunk_size)
    row_store = rows_store(chain)
    try:
        _landmarks.place_points(
            X, fit, rows_per_chunk, chain.engine, chain.report.progress("placement"), sink=sink, store=row_store
        )
    finally:
        if row_store is not None:
            row_store.remove()
    attrs = {"landmarks": int(rows.size), "n_snapped": snapped[0]}
    if out.graph.has("outlier") and out.graph.outlier.any():
        attrs["n_outliers"] = int(out.graph.outlier.sum())  # landmarks left out of the solve, then placed
    if truth is not None:  # from the rows as written, in chunks

        def read(start, stop):
            return writer.read("Z", start, stop), np.asarray(truth[start:stop], np.float64)

        attrs["affine_error"] = affine_error_chunked(read, n)
        attrs["rigid_error"] = rigid_error_chunked(read, n)
    return attrs
