"""The embedding: the loop over the steps, the (k, K) retry and the landmark branch, for every front end.

:func:`embed_points` is the only place the chain is written out: it picks the
landmarks (:mod:`sakecli.core.landmarks`) when ``solve.landmarks`` asks for
them, runs the steps of :data:`sakecli.core.steps.STEPS` in order (their
bodies are the ``compute_*`` functions of :mod:`sakecli.core.steps`), and —
when neither k nor K was given — tries the next candidate pair
(:func:`neighbor_candidates`) whenever the self-check of the result fails,
keeping the best attempt.  What it decides (the pair, the landmarks) reaches
every step as its parameters, so this module is in no step's code fingerprint.

Every step runs as ``store.step(name, params, inputs, compute)``: ``params``
are the resolved values of the options the step's result depends on,
``inputs`` the names of the earlier results it reads (``"data"`` is the data),
and ``compute()`` returns its ``(datasets, attrs)`` — exactly the fields of
its result class (:data:`sakecli.core.steps.results.RESULTS`), or, for a
streamed step, writes them through the writer it is given.  The store decides
whether to compute, and hands back the step's typed result: the estimator's
:class:`MemoryStore` always computes (and keeps the results of one call, so the
best attempt is not recomputed); the command line's store
(:class:`sakecli.run.store.ArtifactStore`) checkpoints each step to an HDF5
artifact and skips a step whose artifact is fresh, its result then read from
the file as it is used.  Both get the same results from the same code, so their
embeddings are bit-identical.
"""

import functools
from dataclasses import dataclass, field

import numpy as np

from . import graph as _graph
from . import landmarks as _landmarks
from . import policy, steps
from .errors import SakeError
from .landmarks import landmark_rows
from .steps import STEP, STEP_NAMES
from .store import MemoryStore, Silent

#: at most this many (k, K) pairs are tried when the self-check fails
MAX_CANDIDATES = 3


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
    graph, neighborhoods, local, assemble, solve : the steps' results (:mod:`sakecli.core.steps.results`);
        the steps after ``stop_after`` are None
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
    X : (n, D) array or memory map; with ``opts.graph_metric == 'precomputed'`` an (n, n) distance graph
        (a sparse matrix whose stored entries are edge lengths, or a dense array of every pair;
        :mod:`sakecli.core.steps.precomputed`)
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
    count = _landmarks.landmark_count(opts, X.shape[0])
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
    for k, K in first.solve.suggested_neighbors or []:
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
    """Fewer self-check failures, then lower median distortion (of the spectral start's output: the pair kept
    is the one that serves the spectral solve best; core/geodesic.py may then finish it from another start)."""
    return len(attempt.solve.retry_failures), float(attempt.solve.retry_distortion)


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
                "graph.metric": opts.graph_metric,
                "graph.k": k_set,
                "graph.algorithm": opts.graph_algorithm,
                "graph.components": opts.graph_components,
                "graph.denoise": opts.graph_denoise,
                "graph.outliers": opts.graph_outliers,
                "solve.landmarks": landmarks,
            },
            {"data": None},
            lambda: steps.compute_graph(self, k_set, K_set),
        )
        out.landmark_rows = out.graph.landmark_rows if self.count is not None else None
        out.k = int(out.graph.k)
        out.K = int(K_set or out.graph.default_K)
        for name, params, compute, streamed in self._later_steps(out):
            if stop_after is not None and STEP_NAMES.index(name) > STEP_NAMES.index(stop_after):
                break
            inputs = {s: (None if s == "data" else getattr(out, s)) for s in STEP[name].inputs}
            setattr(out, name, store.step(name, params, inputs, compute, streamed))
        if out.solve is not None:
            out.tried = [(out.k, out.K, list(out.solve.retry_failures))]
        return out

    def _later_steps(self, out):
        """(name, params, compute, streamed) of the steps after the graph."""
        opts = self.opts
        modes = policy.default_modes(opts.dim, out.graph.precomputed) if opts.solve_modes is None else opts.solve_modes
        method = opts.solve_method
        if method == "auto":
            from .solve import cholmod_available

            method = "auto: cholmod" if cholmod_available() else "auto: superlu"
        return (
            ("neighborhoods", {"neighborhoods.K": out.K}, lambda: steps.compute_neighborhoods(self, out), False),
            (
                "local",
                {"local.correction": opts.local_correction, "local.smooth": opts.local_smooth},
                lambda writer: steps.compute_local(self, out, writer),
                STEP["local"].streamed,
            ),
            (
                "assemble",
                {},
                lambda: steps.compute_assemble(out.neighborhoods.index, out.local.basis, self.report),
                False,
            ),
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
                (lambda writer: steps.compute_solve(self, out, writer))
                if self.count is not None
                else (lambda: steps.compute_solve(self, out)),
                self.count is not None,
            ),  # landmark mode: every row written as it is placed
        )

    # -- the steps -----------------------------------------------------------------------------------------

    def suggested_neighbors(self, out):
        """Other (k, K) pairs to try after a failed self-check (:func:`neighbor_candidates`)."""
        n = int(out.graph.n_points)
        pairs = neighbor_candidates(self.opts.dim, out.graph.noisy)
        return [list(p) for p in pairs if tuple(p) != (out.k, out.K) and p[1] < n]
