"""The stages of the embedding, declared: what each reads, what its result depends on, what it writes.

Only data: importing it costs nothing (the command line builds one command per
stage from it before it loads the numerical stack).  The runner is
:mod:`sakecli.stages`, the chain :mod:`sakecli.core.embed`.
"""

from dataclasses import dataclass


@dataclass(frozen=True)
class Stage:
    """One stage of the embedding: what it reads, what its result depends on, what it writes.

    Attributes
    ----------
    name : str
    inputs : tuple of str
        What it reads: ``"data"`` (the input data) or earlier stages.
    params : tuple of str
        The config keys (dotted) whose resolved values its result depends on.
        Every config key is declared by exactly one stage, or in :data:`NEUTRAL`;
        a later stage that also reads it depends on it through this stage's
        hash, which is part of its own (see :meth:`sakecli.stages.CheckpointStore.step_hash`).
    code : tuple of str
        Modules whose source is the stage's code fingerprint.
    schema : str
        Name of its artifact schema in :data:`sakecli.artifacts.SCHEMAS`.
    help : str
        The help of its command (``sake <name>``), for the stages of the embedding.
    """

    name: str
    inputs: tuple
    params: tuple
    code: tuple
    schema: str
    help: str = ""


_DATA_KEYS = (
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

#: the stages, in order; each reads only "data" and the stages before it
STAGE_TABLE = (
    # the graph of the landmarks when solve.landmarks selects a subset (sakecli/core/landmarks.py)
    Stage(
        "graph",
        ("data",),
        _DATA_KEYS
        + (
            "dim",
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
            "sakecli.core.denoise_kernels",
            "sakecli.core.local",
            "sakecli.core.pipeline",
            "sakecli.core.landmarks",
            "sakecli.data.loaders",
            "sakecli.data.sources",
            "sakecli.data.images",
            "sakecli.data.generators",
            "sakecli.core.embed",
        ),
        "graph",
        "Build the symmetric kNN proximity graph (graph.h5).",
    ),
    Stage(
        "neighborhoods",
        ("graph",),
        ("neighborhoods.K",),
        (
            "sakecli.core.neighborhoods",
            "sakecli.core.dijkstra",
            "sakecli.core.native",
            "sakecli.core.limits",
            "sakecli.core.pipeline",
            "sakecli.core.embed",
        ),
        "neighborhoods",
        "Geodesic K-neighborhoods by bounded Dijkstra (neighborhoods.h5).",
    ),
    Stage(
        "local",
        ("data", "graph", "neighborhoods"),
        ("local.correction", "local.smooth"),
        (
            "sakecli.core.local",
            "sakecli.core.local_kernels",
            "sakecli.core.native",
            "sakecli.core.pipeline",
            "sakecli.engine",
            "sakecli.core.chunks",
            "sakecli.core.embed",
        ),
        "local",
        "Corrected local distances, local MDS and affine-kernel bases (local.h5).",
    ),
    Stage(
        "assemble",
        ("neighborhoods", "local"),
        (),
        ("sakecli.core.assemble", "sakecli.core.assemble_kernels", "sakecli.core.pipeline", "sakecli.core.embed"),
        "assemble",
        "Assemble the sparse quadratic form Q (assemble.h5).",
    ),
    Stage(
        "solve",
        ("data", "graph", "neighborhoods", "local", "assemble"),
        ("solve.rescale", "solve.modes", "solve.tol", "solve.seed", "solve.method", "solve.warm_start"),
        (
            "sakecli.core.solve",
            "sakecli.core.assemble",
            "sakecli.core.isometric",
            "sakecli.core.selfcheck",
            "sakecli.core.embed",
            "sakecli.core.quality",
            "sakecli.core.pipeline",
            "sakecli.core.landmarks",
            "sakecli.core.transform",
            "sakecli.core.placement_kernels",
            "sakecli.core.denoise",
            "sakecli.core.denoise_kernels",
            "sakecli.core.precomputed",
            "sakecli.engine",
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
