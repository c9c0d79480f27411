"""The embedding: the whole chain of steps and all its policy, for every front end.

:func:`embed_points` is the only place the chain is written out: it picks the
landmarks (:mod:`sakecli.core.landmarks`) when ``solve.landmarks`` asks for
them, builds the graph (resolving k and K from the data's noise level and
projecting noisy points, :mod:`sakecli.core.denoise`), the neighborhoods, the
local unfoldings and Q, solves, places every row from the landmarks, and —
when neither k nor K was given — tries the next candidate pair
(:func:`neighbor_candidates`) whenever the self-check of the result fails,
keeping the best attempt.

Every step runs as ``store.step(name, params, inputs, compute)``: ``params``
are the resolved values of the options the step's result depends on,
``inputs`` the names of the earlier results it reads (``"data"`` is the data),
and ``compute()`` returns its ``(datasets, attrs)`` — exactly the fields of
its artifact schema (:data:`sakecli.io.schema.SCHEMAS`), or, for a streamed
step, writes them through the writer it is given.  The store decides whether
to compute: the estimator's :class:`MemoryStore` always does (and keeps the
results of one call, so the best attempt is not recomputed); the command
line's store (:class:`sakecli.run.store.ArtifactStore`) checkpoints each step to
an HDF5 artifact and skips a step whose artifact is fresh.  Both get the same
results from the same code, so their embeddings are bit-identical.
"""

import functools
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from . import denoise as _denoise
from . import graph as _graph
from . import landmarks as _landmarks
from . import outliers as _outliers
from . import policy, steps
from . import transform as _transform
from .chunks import in_order
from .errors import SakeError
from .landmarks import landmark_fit, landmark_rows
from .local import LocalProblem, centred_gram, local_cpu_seconds, neighborhoods_per_call, unfold_chunk
from .neighborhoods import check_neighborhood_size
from .quality import affine_error, affine_error_chunked, rigid_error, rigid_error_chunked
from .steps import STEP, STEP_NAMES
from .store import MemoryStore, Silent

#: at most this many (k, K) pairs are tried when the self-check fails
MAX_CANDIDATES = 3


#: steps print what they start on inputs at least this large (they take seconds or more)
LARGE = 50000

#: the local step says what it costs when its estimate (core.local.local_cpu_seconds) is above this
LONG_LOCAL_SECONDS = 600

#: what becomes of the outliers' rows, by graph.outliers (the line of the graph step)
OUTLIER_PLACEMENT = {"place": "placed by the out-of-sample map", "nan": "their rows NaN"}


def neighbor_candidates(d, noisy):
    """(k, K) pairs tried in order when k and K are not given: the defaults, then a wider and a tighter pair.

    The defaults (:func:`policy.default_neighbors`) passed the self-check on
    every dataset measured; the alternatives are for data they do not suit:
    a larger k and K for sparse or uneven sampling, and K = k (the most local
    unfoldings) where neighborhoods straddle a fold of the manifold.
    """
    k, K = policy.default_neighbors(d, noisy)
    wider = (k + 4, (K // k) * (k + 4))
    tighter = (k + 2, k + 2)
    return [(k, K), wider, tighter][:MAX_CANDIDATES]


# -- results and stores ------------------------------------------------------------------------------------


@dataclass
class Embedding:
    """What :func:`embed_points` returns: the step results of the attempt kept, and what was tried.

    Attributes
    ----------
    graph, neighborhoods, local, assemble, solve : StepResult (or the store's artifacts); the steps after
        ``stop_after`` are None
    k, K : int, the pair used
    tried : list of (k, K, failures), every pair tried, in order
    landmark_rows : (l,) int64 rows of X the landmark solve embedded, or None (the full solve)
    """

    graph: object = None
    neighborhoods: object = None
    local: object = None
    assemble: object = None
    solve: object = None
    k: int = 0
    K: int = 0
    tried: list = field(default_factory=list)
    landmark_rows: object = None

    def points(self, X):
        """(m, D) the distinct points lengths were measured on: projected when the graph step denoised them."""
        g = self.graph
        return g["denoised"] if "denoised" in g.datasets else np.asarray(X[g["unique_rows"]])

    def proximity_graph(self):
        """The CSR proximity graph of the distinct points."""
        g = self.graph
        return steps.graph_from_arrays(g["graph_indptr"], g["graph_indices"], g["graph_data"])

    def noisy(self):
        """The noisy policy of the graph step's points (:func:`policy.embeds_as_noisy`)."""
        return policy.embeds_as_noisy(self.graph.attrs["noise_level"], "denoised" in self.graph.datasets)


# -- the chain ---------------------------------------------------------------------------------------------


def embed_points(
    X,
    opts,
    *,
    store=None,
    engine=None,
    report=None,
    truth=None,
    names=None,
    solve_attrs=None,
    stop_after=None,
    retry=True,
):
    """The embedding of X (n, D) into R^opts.dim, with the (k, K) retry of the module docstring.

    Parameters
    ----------
    X : (n, D) array or memory map
    opts : :class:`sakecli.params.EmbedOptions` (any object with its attributes)
    store : the store the steps run in (default: a :class:`MemoryStore`)
    engine : where the chunked work runs (:mod:`sakecli.run.engine`); default this process
    report : reporter with log, warn (message templates naming options by ``{config.key}``), progress and
        solver_progress (default :class:`Silent`)
    truth : (n, d') array, optional; the solve step records affine_error and rigid_error against it
    names : (n,) array of names, optional; recorded per row by the solve step
    solve_attrs : dict, optional; more attributes of the solve step's result
    stop_after : str, optional; the last step to run (default: all of :data:`sakecli.core.steps.STEP_NAMES`)
    retry : bool, try the other candidate pairs when k and K are not given and the self-check fails

    Returns
    -------
    :class:`Embedding`
    """
    store = MemoryStore() if store is None else store
    report = Silent() if report is None else report
    count = _landmarks.resolve_landmarks(opts.solve_landmarks, X.shape[0], opts.dim)
    if count is not None:
        report.log(
            f"  landmark mode: {count} of {X.shape[0]} points embedded, the others placed from them (solve.landmarks)"
        )
    context = _Chain(X, count, opts, store, engine, report, truth, names, solve_attrs or {})
    pair = (opts.graph_k, opts.neighborhoods_K)
    result = context.attempt(pair, stop_after)
    if result.solve is None or not retry or pair != (None, None) or not store.computed:
        return result  # (nothing computed: every step was fresh, the answer an earlier call kept)
    return _retried(context, result)


def _retried(context, first):
    """The (k, K) retry: the suggested pairs in turn while the self-check fails; the best attempt is kept."""
    attempts = [first]
    current = first  # the attempt whose results the store holds last
    for k, K in first.solve.attrs.get("suggested_neighbors") or []:
        if not attempts[-1].tried[-1][2]:
            break
        context.report.warn(f"self-check failed at (k, K) = {tuple(attempts[-1].tried[-1][:2])}; trying ({k}, {K})")
        try:
            attempts.append(context.attempt((int(k), int(K))))
            current = attempts[-1]
        except SakeError as exc:  # e.g. K beyond the points
            context.report.warn(f"({k}, {K}) cannot be tried: {exc}")
            current = None
    best = min(attempts, key=_score)
    if best is not current:
        best = context.attempt((best.k, best.K) if best is not first else (None, None))
    best.tried = [a.tried[-1] for a in attempts]
    return best


def _score(attempt):
    """Fewer self-check failures, then lower median distortion."""
    attrs = attempt.solve.attrs
    return len(attrs["check_failures"]), float(attrs["check_distortion"])


@dataclass
class _Chain:
    """One call of :func:`embed_points`: what every attempt shares.

    The landmark rows, the points the graph is built on and their duplicates
    are computed when a step is computed, not before: a rerun whose steps
    are all fresh selects nothing (the graph artifact holds the rows).
    """

    X: object
    count: object  # landmarks (None: the full solve)
    opts: object
    store: object
    engine: object
    report: object
    truth: object
    names: object
    solve_attrs: dict
    #: (points, patch, sigma) of the graph step's projection, once made: the projection does not depend on
    #: k, so the (k, K) retry's other pairs reuse it
    projected: tuple = None

    @functools.cached_property
    def rows(self):
        """The landmark rows of X, or None for the full solve."""
        return landmark_rows(self.X, self.opts, getattr(self.store, "landmark_memo", None))

    @functools.cached_property
    def points(self):
        """The points the graph step embeds: X, or its landmark rows."""
        return self.X if self.rows is None else np.asarray(self.X[self.rows])

    @functools.cached_property
    def duplicates(self):
        """(unique_rows, inverse) of :attr:`points` (:func:`sakecli.core.graph.merge_duplicates`)."""
        return _graph.merge_duplicates(self.points)

    def attempt(self, pair, stop_after=None):
        """The steps at one (k, K) setting (None: from the data), up to ``stop_after``."""
        opts, store = self.opts, self.store
        k_set, K_set = pair
        out = Embedding()
        landmarks = "none" if self.count is None else int(self.count)
        out.graph = store.step(
            "graph",
            {
                "dim": opts.dim,
                "graph.k": k_set,
                "graph.algorithm": opts.graph_algorithm,
                "graph.components": opts.graph_components,
                "graph.denoise": opts.graph_denoise,
                "graph.outliers": opts.graph_outliers,
                "solve.landmarks": landmarks,
            },
            {"data": None},
            lambda: self.graph_step(k_set, K_set),
        )
        out.landmark_rows = out.graph["landmark_rows"] if self.count is not None else None
        out.k = int(out.graph.attrs["k"])
        out.K = int(K_set or out.graph.attrs["default_K"])
        for name, params, compute, streamed in self._later_steps(out):
            if stop_after is not None and STEP_NAMES.index(name) > STEP_NAMES.index(stop_after):
                break
            inputs = {s: (None if s == "data" else getattr(out, s)) for s in STEP[name].inputs}
            setattr(out, name, store.step(name, params, inputs, compute, streamed))
        if out.solve is not None:
            out.tried = [(out.k, out.K, list(out.solve.attrs["check_failures"]))]
        return out

    def _later_steps(self, out):
        """(name, params, compute, streamed) of the steps after the graph."""
        opts = self.opts
        modes = policy.default_modes(opts.dim) if opts.solve_modes is None else opts.solve_modes
        method = opts.solve_method
        if method == "auto":
            from .solve import cholmod_available

            method = "auto: cholmod" if cholmod_available() else "auto: superlu"
        return (
            ("neighborhoods", {"neighborhoods.K": out.K}, lambda: self.neighborhoods_step(out), False),
            (
                "local",
                {"local.correction": opts.local_correction, "local.smooth": opts.local_smooth},
                lambda writer: self.local_step(out, writer),
                STEP["local"].streamed,
            ),
            ("assemble", {}, lambda: assemble_step(out.neighborhoods["index"], out.local["basis"], self.report), False),
            (
                "solve",
                {
                    "solve.rescale": opts.solve_rescale,
                    "solve.modes": modes,
                    "solve.tol": opts.solve_tol,
                    "solve.seed": opts.solve_seed,
                    "solve.method": method,
                    "solve.warm_start": opts.solve_warm_start,
                },
                (lambda writer: self.solve_step(out, writer))
                if self.count is not None
                else (lambda: self.solve_step(out)),
                self.count is not None,
            ),  # landmark mode: every row written as it is placed
        )

    # -- the steps -----------------------------------------------------------------------------------------
    def graph_step(self, k, K):
        """The proximity graph of the distinct points (landmarks), resolving k and the default K from the data.

        Returns (datasets, attrs) of the graph schema.
        """
        opts, report = self.opts, self.report
        X, d = self.points, opts.dim
        if X.shape[0] >= LARGE:
            report.log(f"  nearest neighbours of {X.shape[0]} points in R^{X.shape[1]}")
        duplicates = self.duplicates
        gram = None  # huge D, few points: one Gram matrix serves the kNN, the noise level and the local step
        if policy.use_global_gram(duplicates[0].size, X.shape[1]):
            gram = centred_gram(X[duplicates[0]])
        outlier = self.outliers(duplicates, gram is not None)
        if outlier.any():  # left out from here on, as the rows graph.components: largest drops
            duplicates = _outliers.without(duplicates, outlier)
            report.log(
                f"  outliers: {int(np.sum(outlier))} of {outlier.size} distinct points lie off the manifold: left "
                f"out of the graph, {OUTLIER_PLACEMENT[opts.graph_outliers]} (graph.outliers = "
                f"{opts.graph_outliers})"
            )
        distinct = duplicates[0]
        # the graph records the default K; the neighborhoods step takes K from the setting or from it
        default_K, noise, knn = None, None, None

        def resolved(points, gram):
            """(k, default K, noise level, kNN) of the distinct rows of ``points``, from the data."""
            return policy.resolve_neighbors(
                points[distinct],
                d,
                None,
                None,
                opts.graph_algorithm,
                gram=gram,
                distinct=True,
                return_knn=True,
                denoise=opts.graph_denoise,
            )

        resolve = k is None
        if resolve:
            k, default_K, noise, knn = resolved(X, gram)
        principal = None
        if gram is not None and opts.graph_denoise == "auto" and self.rows is None:
            if noise is None:
                noise = resolved(X, gram)[2]
            if policy.is_noisy(noise):  # noisy huge-D points: their principal coordinates from here on
                principal = _denoise.principal_subspace(X[distinct], gram, d)
                X, gram, default_K, noise, knn = (np.asarray(X) - principal[0]) @ principal[1], None, None, None, None
                report.log(
                    f"  noisy points in R^{principal[1].shape[0]}: {principal[1].shape[1]} principal "
                    f"coordinates above the noise"
                )
                if resolve:
                    k, default_K, noise, knn = resolved(X, None)
        res = steps.step_graph(
            X,
            k,
            opts.graph_algorithm,
            opts.graph_components,
            gram=gram,
            d=d,
            duplicates=duplicates,
            measure_noise=noise is None,
            knn=knn,
            noise=noise,
            denoise=opts.graph_denoise,
            projected=self.projected,
        )
        noise = res.pop("noise")
        projected, patch, sigma = res.pop("points"), res.pop("denoise_patch"), res.pop("noise_sigma")
        if projected is not None:
            self.projected = (projected, patch, sigma)
        if principal is not None:
            res["principal_mean"], res["principal_basis"] = principal
            projected = X[res["unique_rows"]] if projected is None else projected
        placement = res.pop("placement_patch")
        if default_K is None:
            default_K = policy.default_geodesic_K(
                k, policy.embeds_as_noisy(noise, projected is not None), d, distinct.size
            )
        shown_K = K or default_K
        how = (
            f", projected onto the manifold (patches of {patch} points, noise sigma {sigma:.2g})"
            if projected is not None
            else ""
        )
        report.log(
            f"  noise level {noise:.1e} ({'noisy' if policy.is_noisy(noise) else 'clean'}{how}): k = {k}, K = {shown_K}"
        )
        if projected is not None:
            res["denoised"] = projected
        if res["gram"] is None:
            res.pop("gram")
        G = res.pop("graph")
        sizes = res.pop("component_sizes")
        check_neighborhood_size(shown_K, d)
        n, m = X.shape[0], res["unique_rows"].size
        inverse = res["inverse"]
        n_dup = n - int(np.unique(inverse[inverse >= 0]).size) - int(np.sum(inverse < 0))
        if n_dup:
            report.log(f"  merged {n_dup} duplicate points; every input row keeps a coordinate")
        if len(sizes) > 1 and opts.graph_components == "largest":
            report.warn(
                f"the graph has {_graph.describe_components(sizes)}: embedding only the largest; the other "
                f"points get no coordinate"
            )
        elif len(sizes) > 1:
            report.warn(policy.disconnected_warning(k, sizes))
        res.update(graph_indptr=G.indptr.astype(np.int64), graph_indices=G.indices.astype(np.int64), graph_data=G.data)
        res["outlier"] = outlier[self.duplicates[1]].astype(np.int64)
        extra = {}
        if self.rows is not None:  # rows of the data from here on; inverse stays over the landmarks
            res["unique_rows"] = self.rows[res["unique_rows"]]
            res["landmark_rows"] = self.rows
            extra = {"landmarks": int(self.rows.size), "n_data": int(self.X.shape[0])}
        return res, {
            **extra,
            "n_input": n,
            "n_points": m,
            "n_duplicates": n_dup,
            "n_edges": int(G.nnz // 2),
            "component_sizes": [int(c) for c in sizes],
            "k": int(k),
            "default_K": int(default_K),
            "noise_level": noise,
            "denoise_patch": int(patch),
            "noise_sigma": float(sigma),
            "placement_patch": int(placement),
            "ambient_dim": int(X.shape[1]),
            "n_outliers": int(res["outlier"].sum()),
            "outliers": opts.graph_outliers,  # (the solve step places their rows or leaves them NaN by it)
        }

    def outliers(self, duplicates, huge):
        """(m,) bool: the distinct points of :attr:`points` that lie off the manifold (:mod:`sakecli.core.outliers`);
        none when ``graph.outliers`` is 'keep', on the huge-D path of one Gram matrix (``huge``) or in landmark
        mode.

        Not in landmark mode: left out of the landmarks, the flagged points of sparse noise (10% of 50,000
        points moved by U(-1, 1)) took the landmarks below the noise threshold, so that they were not
        projected and neither were the rows placed from them (affine_error 9.7e-3 against 2.0e-4).
        """
        m = duplicates[0].size
        if self.opts.graph_outliers == "keep" or huge or self.rows is not None:
            return np.zeros(m, bool)
        return _outliers.detect(self.points[duplicates[0]], self.opts.dim, self.opts.graph_algorithm)

    def neighborhoods_step(self, out):
        """Geodesic K-neighborhoods of the graph's points; (datasets, attrs) of the neighborhoods schema."""
        graph = out.proximity_graph()
        if graph.shape[0] >= LARGE:
            self.report.log(f"  bounded Dijkstra from {graph.shape[0]} points (K = {out.K})")
        res = steps.step_neighborhoods(graph, out.K, pad_small=self.opts.graph_components == "each")
        small = steps.small_components(res["index"], out.graph["labels"], out.K)
        if small:
            self.report.warn(policy.small_components_warning(small, out.K))
        return res, {"K": out.K}

    def local_step(self, out, writer):
        """Local unfoldings of every neighborhood, written through ``writer`` chunk by chunk; returns the attrs."""
        opts, report = self.opts, self.report
        index = out.neighborhoods["index"]
        d = opts.dim
        n, m = index.shape
        gram = out.graph.datasets.get("gram")
        shapes = local_layout(n, m, d)
        for name, (shape, dtype) in shapes.items():
            writer.create(name, shape, dtype)
        totals = {"n_degenerate": 0, "n_disc": 0, "residual": 0.0}

        def sink(start, stop, res):
            for name in shapes:
                writer.append(name, res[name])
            totals["n_degenerate"] += int(np.sum(res["rank"] < d))
            totals["n_disc"] += int(res["n_disconnected"].sum())
            totals["residual"] += float(res["mds_residual"].sum())

        cpu = local_cpu_seconds(n, m)
        if cpu > LONG_LOCAL_SECONDS:
            report.log(
                f"  note: the local stage is O(n K^3): about {cpu / 60:.0f} CPU-minutes for {n} "
                f"neighbourhoods of K + 1 = {m} points; a smaller neighborhoods.K costs far less "
                f"(the default here is {int(out.graph.attrs['default_K'])})"
            )
        points = out.points(self.X) if gram is None else None
        if gram is None and getattr(self.engine, "distributed", False):
            # the neighbourhoods as chunked tasks (a precomputed Gram matrix stays here: it is n x n)
            problem = LocalProblem(points, out.proximity_graph(), d, opts.local_correction, opts.local_smooth)
            check_neighborhood_size(m - 1, d)
            report.log(f"  unfolding {n} neighborhoods on {self.engine.where}")
            bounds = _landmarks.chunk_bounds(n, neighborhoods_per_call(opts.local_chunk_size, m))
            self.engine.map_chunks(
                unfold_chunk,
                index,
                bounds,
                problem,
                in_order(lambda i, res: sink(*bounds[i], res)),
                report.progress("local"),
            )
        else:
            steps.step_local(
                points,
                index,
                out.proximity_graph(),
                d,
                opts.local_correction,
                opts.local_chunk_size,
                report.progress("local"),
                opts.local_smooth,
                gram,
                sink=sink,
            )
        if totals["n_degenerate"]:
            report.log(
                f"  {totals['n_degenerate']} degenerate neighborhoods (rank < dim): they constrain fewer directions"
            )
        return {
            "n_degenerate": totals["n_degenerate"],
            "n_pairs_without_local_path": totals["n_disc"],
            "mean_mds_residual": totals["residual"] / max(n, 1),
        }

    def solve_step(self, out, writer=None):
        """The embedding from Q; (datasets, attrs) of the solve schema.

        In landmark mode (``writer`` given) every row is placed from the
        landmark embedding and its rows are written through ``writer`` chunk
        by chunk as they are placed (:meth:`place_from_landmarks`); the attrs
        are returned.
        """
        opts, report = self.opts, self.report
        a = out.assemble
        Q = sp.csr_matrix((a["data"], a["indices"], a["indptr"]), shape=tuple(a["shape"]))
        loc = out.local
        index = out.neighborhoods["index"]
        labels = out.graph["labels"]
        v0 = None
        if opts.solve_warm_start and labels.max() == 0:
            v0 = self.store.warm_start(Q.shape[0])
            if v0 is not None:
                report.log("  eigensolver started from the previous embedding")
        report.log(f"  factorizing Q ({Q.shape[0]} x {Q.shape[0]}, {Q.nnz} nonzeros)")
        res = steps.step_solve_components(
            Q,
            index,
            loc["Y"],
            loc["basis"],
            opts.dim,
            labels,
            rescale=opts.solve_rescale,
            seed=opts.solve_seed,
            tol=opts.solve_tol,
            v0=v0,
            modes=opts.solve_modes,
            method=opts.solve_method,
            progress=report.solver_progress(),
            mds_residual=loc["mds_residual"],
        )
        failures = res["check"]["failures"]
        attrs = {
            "n_solves": res["n_solves"],
            "factorization": res["factorization"],
            "metric_residual": res["metric_residual"],
            "selection_ambiguity": res["ambiguity"],
            "modes": int(res["eigenvalues"].size),
            "spectral_gap": res["spectral_gap"],
            "selected_modes": res["selected"],
            "mean_mds_residual": float(loc["mds_residual"].mean()),
            "mean_relative_position_error": float(res["relative_position_error"].mean()),
            **steps.check_attrs(res["check"]),
            "suggested_neighbors": self.suggested_neighbors(out) if failures else [],
            **self.solve_attrs,
        }
        spectral = {name: res[name] for name in ("eigenvalues", "eigenvectors", "metric", "metric_spectrum")}
        if writer is not None:
            for name, value in spectral.items():
                writer.put(name, value)
            return {**attrs, **self.place_from_landmarks(out, res, writer)}
        inverse = out.graph["inverse"]
        outlier = out.graph["outlier"].astype(bool) if "outlier" in out.graph.datasets else np.zeros(inverse.size, bool)
        # input rows that get a coordinate: all unless graph.components: largest (the outliers' by their own)
        rows = np.flatnonzero((inverse >= 0) | outlier)
        embedded = inverse[rows] >= 0
        inverse = inverse[rows]
        datasets = {
            "Z": res["Z"][inverse],
            "input_rows": rows,
            **spectral,
            "mds_residual": loc["mds_residual"][inverse],
            "relative_position_error": res["relative_position_error"][inverse],
            "distortion": res["check"]["per_point_distortion"][inverse],
        }
        if not embedded.all():
            apart = rows[~embedded]
            for name in ("Z", "mds_residual", "relative_position_error", "distortion"):
                datasets[name][~embedded] = np.nan
            if out.graph.attrs.get("outliers", "place") == "place":  # graph.outliers, as the graph step saw it
                placed = self.place_outliers(out, res["Z"], apart)
                datasets["Z"][~embedded], datasets["mds_residual"][~embedded] = placed["Z"], placed["mds_residual"]
            attrs["n_outliers"] = int(apart.size)
        if self.truth is not None:
            U = np.asarray(self.truth)[rows]
            datasets["truth"] = U
            # against the rows the solve embedded (the outliers' truth, if any, is not on the manifold)
            attrs["affine_error"] = affine_error(datasets["Z"][embedded], U[embedded])
            attrs["rigid_error"] = rigid_error(datasets["Z"][embedded], U[embedded])
        if self.names is not None:
            datasets["names"] = np.asarray(self.names, dtype="S")[rows]
        return datasets, attrs

    def place_outliers(self, out, Z, rows):
        """The out-of-sample placement (:func:`sakecli.core.transform.transform_points`) of the input ``rows``
        left out as outliers, from the embedding Z of the graph's distinct points, each projected onto the
        fit of its nearest points first (at least :func:`sakecli.core.denoise.min_patch` of them: placed as
        given, the sparse-noise roll's flagged points raised its affine_error from 5.3e-4 to 1.7e-3)."""
        opts = self.opts
        points = out.points(self.X)
        return _transform.transform_points(
            self.X[rows],
            points,
            out.proximity_graph(),
            Z,
            _graph.NearestIndex(points, opts.graph_algorithm),
            out.k,
            out.K,
            opts.dim,
            opts.local_correction,
            opts.local_chunk_size,
            smooth=opts.local_smooth,
            patch=max(int(out.graph.attrs.get("placement_patch", 0)), _denoise.min_patch(opts.dim)),
        )

    def rows_store(self):
        """Where a distributed engine's workers keep the placed rows themselves (the store's row store, handed in
        by the front end), or None: the rows come back with the tasks."""
        row_store = getattr(self.store, "row_store", None)
        if row_store is None or not getattr(self.engine, "writes_rows", False):
            return None
        return row_store()

    def suggested_neighbors(self, out):
        """Other (k, K) pairs to try after a failed self-check (:func:`neighbor_candidates`)."""
        n = int(out.graph.attrs["n_points"])
        pairs = neighbor_candidates(self.opts.dim, out.noisy())
        return [list(p) for p in pairs if tuple(p) != (out.k, out.K) and p[1] < n]

    def place_from_landmarks(self, out, res, writer):
        """Landmark mode: every input row placed from the landmark solve ``res``, written chunk by chunk.

        Z and mds_residual come from the placement (a landmark row keeps its
        solved coordinate), relative_position_error and distortion are the
        landmark solve's at the landmarks' rows and NaN elsewhere; with ground
        truth its rows and the errors (in chunks, :mod:`sakecli.core.quality`),
        with names theirs.  Nothing of size n is held: each chunk is written as
        it is placed.  Returns the attributes.
        """
        opts, X, rows = self.opts, self.X, out.landmark_rows
        n, Z_landmarks = X.shape[0], res["Z"]
        inverse = out.graph["inverse"]  # the distinct landmark of each landmark row (-1: left out, an outlier)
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
        truth = None if self.truth is None else self.truth
        if truth is not None:
            layout["truth"] = ((n,) + tuple(np.shape(truth)[1:]), np.float64)
        names = None if self.names is None else np.asarray(self.names, dtype="S")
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
        where = getattr(self.engine, "where", "this process")
        self.report.log(f"  placing {n} points from {rows.size} landmarks ({where})")
        rows_per_chunk = _landmarks.placement_rows(opts.local_chunk_size)
        rows_store = self.rows_store()
        try:
            _landmarks.place_points(
                X, fit, rows_per_chunk, self.engine, self.report.progress("placement"), sink=sink, store=rows_store
            )
        finally:
            if rows_store is not None:
                rows_store.remove()
        attrs = {"landmarks": int(rows.size), "n_snapped": snapped[0]}
        if "outlier" in out.graph.datasets and out.graph["outlier"].any():
            attrs["n_outliers"] = int(out.graph["outlier"].sum())  # landmarks left out of the solve, then placed
        if truth is not None:  # from the rows as written, in chunks

            def read(start, stop):
                return writer.read("Z", start, stop), np.asarray(truth[start:stop], np.float64)

            attrs["affine_error"] = affine_error_chunked(read, n)
            attrs["rigid_error"] = rigid_error_chunked(read, n)
        return attrs


def local_layout(n, m, d):
    """{dataset: (shape, dtype)} of the local step's result for n neighborhoods of m = K + 1 points in R^d."""
    return {
        "Y": ((n, m, d), np.float64),
        "basis": ((n, m - 1, d), np.float64),
        "rank": ((n,), np.int64),
        "mds_residual": ((n,), np.float64),
    }


def assemble_step(index, basis, report):
    """The sparse quadratic form Q of the neighborhoods; (datasets, attrs) of the assemble schema."""
    if index.shape[0] >= LARGE:
        report.log(f"  assembling Q from {index.shape[0]} neighborhoods of {index.shape[1]} points")
    Q = steps.step_assemble(index, basis)
    return {
        "data": Q.data,
        "indices": Q.indices.astype(np.int64),
        "indptr": Q.indptr.astype(np.int64),
        "shape": np.asarray(Q.shape, np.int64),
    }, {"nnz": int(Q.nnz)}
