"""The steps of the embedding, declared once; one module a step: graph, neighborhoods, local, assemble, solve
(and precomputed, the graph and solve of a distance graph).

:data:`STEPS` is the one table of the steps (a stage each of `sake run`): what each reads, the config
keys its result depends on, the modules whose source is its code fingerprint, its artifact schema, its
help.  Only data: importing this package costs nothing (the command line builds one command per step
from it before it loads the numerical stack); the step functions (each a pure function of arrays;
``progress`` is an optional callable ``progress(done, total)`` for long loops) are imported from their
modules on first use.  The chain, and the step bodies too, call them through this package, so each has
one place to be looked up (and replaced in a test).  The chain that runs them is :mod:`sakecli.core.embed`.
What each step gives is its typed result, declared in :mod:`sakecli.core.steps.results` (``RESULTS[name]``).
"""

from dataclasses import dataclass


@dataclass(frozen=True)
class Step:
    """One step of the embedding (a stage of `sake run`): what it reads, what its result depends on, what it writes.

    Attributes
    ----------
    name : str
    inputs : tuple of str
        What it reads: ``"data"`` (the input data) or earlier steps.
    params : tuple of str
        The config keys (dotted) whose resolved values its result depends on.
        Every config key is declared by exactly one stage, or in :data:`NEUTRAL`;
        a later stage that also reads it depends on it through this stage's
        hash, which is part of its own (see :meth:`sakecli.run.store.CheckpointStore.step_hash`).
    code : tuple of str
        Modules whose source is the stage's code fingerprint.
    schema : str
        Name of its artifact schema in :data:`sakecli.io.schema.SCHEMAS` (for the embedding's steps, generated
        from the fields of its result class, :data:`sakecli.core.steps.results.RESULTS`).
    help : str
        The help of its command (``sake <name>``), for the stages of the embedding.
    streamed : bool
        Whether its compute always writes its result row block by row block through the writer it is
        handed (the local unfoldings) instead of returning it; the solve is streamed in landmark mode
        only, which the chain decides.
    """

    name: str
    inputs: tuple
    params: tuple
    code: tuple
    schema: str
    help: str = ""
    streamed: bool = False


DATA_KEYS = (
    "data.path",
    "data.dataset",
    "data.truth",
    "data.variable",
    "data.images",
    "data.generator",
    "data.params",
    "data.n",
    "data.seed",
    "data.noise",
)

#: the steps, in order; each reads only "data" and the steps before it
STEPS = (
    # the graph of the landmarks when solve.landmarks selects a subset (sakecli/core/landmarks.py)
    Step(
        "graph",
        ("data",),
        DATA_KEYS
        + (
            "dim",
            "graph.metric",
            "graph.k",
            "graph.algorithm",
            "graph.components",
            "graph.denoise",
            "graph.outliers",
            "solve.landmarks",
        ),
        (
            "sakecli.core.graph",
            "sakecli.core.outliers",
            "sakecli.core.denoise",
            "sakecli.core.kernels.denoise",
            "sakecli.core.local",
            "sakecli.core.steps.graph",
            "sakecli.core.steps.precomputed",
            "sakecli.core.precomputed",
            "sakecli.core.steps.results",
            "sakecli.core.neighborhoods",
            "sakecli.core.policy",
            "sakecli.core.landmarks",
            "sakecli.io.loaders",
            "sakecli.io.checks",
            "sakecli.io.sources",
            "sakecli.io.images",
            "sakecli.data.generators",
        ),
        "graph",
        "Build the symmetric kNN proximity graph (graph.h5).",
    ),
    Step(
        "neighborhoods",
        ("graph",),
        ("neighborhoods.K",),
        (
            "sakecli.core.neighborhoods",
            "sakecli.core.kernels.dijkstra",
            "sakecli.core.native",
            "sakecli.core.limits",
            "sakecli.core.steps.neighborhoods",
            "sakecli.core.steps.results",
            "sakecli.core.policy",
        ),
        "neighborhoods",
        "Geodesic K-neighborhoods by bounded Dijkstra (neighborhoods.h5).",
    ),
    Step(
        "local",
        ("data", "graph", "neighborhoods"),
        ("local.correction", "local.smooth"),
        (
            "sakecli.core.local",
            "sakecli.core.kernels.local",
            "sakecli.core.native",
            "sakecli.core.steps.local",
            "sakecli.core.precomputed",
            "sakecli.core.steps.results",
            "sakecli.core.landmarks",
            "sakecli.core.neighborhoods",
            "sakecli.core.policy",
            "sakecli.run.engine",
            "sakecli.core.chunks",
        ),
        "local",
        "Corrected local distances, local MDS and affine-kernel bases (local.h5).",
        streamed=True,
    ),
    Step(
        "assemble",
        ("neighborhoods", "local"),
        (),
        (
            "sakecli.core.assemble",
            "sakecli.core.kernels.assemble",
            "sakecli.core.steps.assemble",
            "sakecli.core.steps.results",
        ),
        "assemble",
        "Assemble the sparse quadratic form Q (assemble.h5).",
    ),
    Step(
        "solve",
        ("data", "graph", "neighborhoods", "local", "assemble"),
        ("solve.rescale", "solve.modes", "solve.tol", "solve.seed", "solve.method", "solve.warm_start"),
        (
            "sakecli.core.solve",
            "sakecli.core.assemble",
            "sakecli.core.isometric",
            "sakecli.core.geodesic",
            "sakecli.core.selfcheck",
            "sakecli.core.quality",
            "sakecli.core.steps.solve",
            "sakecli.core.steps.precomputed",
            "sakecli.core.steps.results",
            "sakecli.core.graph",
            "sakecli.core.policy",
            "sakecli.core.landmarks",
            "sakecli.core.transform",
            "sakecli.core.kernels.placement",
            "sakecli.core.denoise",
            "sakecli.core.kernels.denoise",
            "sakecli.core.precomputed",
            "sakecli.run.engine",
            "sakecli.core.chunks",
        ),
        "solve",
        "Lowest eigenvectors of Q and the metric rescale (embedding.h5).",
    ),
)

#: config keys that change no result bit, with the reason
NEUTRAL = {
    "output": "where the artifacts go",
    "local.chunk_size": "neighborhoods (and placed points) per batch; each is computed alone",
    "engine.kind": "where the local and placement chunks run; the same chunks and arithmetic everywhere",
    "engine.workers": "how many processes run the chunks",
    "engine.scheduler": "which cluster runs the chunks",
}


#: the step names, in order
STEP_NAMES = tuple(s.name for s in STEPS)
#: the steps by name
STEP = {s.name: s for s in STEPS}

#: the step functions, each in the module of its step
_FUNCTIONS = {
    "compute_graph": "graph",
    "flag_outliers": "graph",
    "step_graph": "graph",
    "graph_from_arrays": "graph",
    "ranked_components": "graph",
    "small_components": "graph",
    "compute_neighborhoods": "neighborhoods",
    "step_neighborhoods": "neighborhoods",
    "compute_local": "local",
    "local_layout": "local",
    "step_local": "local",
    "compute_assemble": "assemble",
    "step_assemble": "assemble",
    "compute_solve": "solve",
    "place_outliers": "solve",
    "place_from_landmarks": "solve",
    "rows_store": "solve",
    "step_solve": "solve",
    "check_attrs": "solve",
    "step_solve_components": "solve",
    "layout_components": "solve",
    "PROBE_SWEEPS": "solve",
    "METRIC_GAP": "solve",
    "COMPONENT_GAP": "solve",
    "compute_graph_precomputed": "precomputed",
    "solve_precomputed": "precomputed",
    "RESULTS": "results",
    "GraphResult": "results",
    "NeighborhoodsResult": "results",
    "LocalResult": "results",
    "AssembleResult": "results",
    "SolveResult": "results",
}


def step_inputs(name):
    """The inputs of step ``name``: ``"data"`` and the earlier steps it reads."""
    return STEP[name].inputs


def __getattr__(name):
    # the step functions load the numerical stack: imported when first asked for
    if name in _FUNCTIONS:
        import importlib

        return getattr(importlib.import_module(f"{__name__}.{_FUNCTIONS[name]}"), name)
    raise AttributeError(name)


__all__ = ["Step", "STEPS", "STEP", "STEP_NAMES", "DATA_KEYS", "NEUTRAL", "step_inputs", *_FUNCTIONS]
