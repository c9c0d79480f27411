"""The typed results of the steps: one frozen dataclass a step, whose fields are its artifact's entries.

A result's fields are the datasets (arrays) and attributes (JSON-able values) its step computes, in the
order its artifact lists them; an optional entry a run did not write is None.  The artifacts' schemas
(:data:`sakecli.io.schema.SCHEMAS`) are generated from these fields, so a field and its artifact entry are
one declaration.  Facts derived from a result (the graph step's points, its noisy policy, its proximity
graph) are computed on it, once.

Both stores hand out these classes: the estimator's builds one from the arrays a step returned
(:meth:`Result.from_parts`); the command line's builds one over an artifact file whose datasets are read
when first used (:meth:`Result.lazily`), so a rerun that skips a step loads only what the next one reads.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field, fields

import numpy as np

DATASET, ATTR = "dataset", "attr"


def dataset(kind, shape, doc, optional=False):
    """A dataset field: ``kind`` 'float', 'int' or 'bytes'; ``shape`` its axes, space separated (see
    :class:`sakecli.io.schema.Field`); ``optional`` when only some runs write it."""
    return field(
        metadata={"entry": DATASET, "kind": kind, "shape": tuple(shape.split()), "doc": doc, "optional": optional}
    )


def attr(doc, optional=False):
    """An attribute field (any JSON-able value)."""
    return field(metadata={"entry": ATTR, "doc": doc, "optional": optional})


#: step name -> its result class
RESULTS = {}


def result_class(step):
    """Declare a step's result: a frozen dataclass (no defaults, no equality: arrays inside) of that step."""

    def declare(cls):
        cls = dataclass(frozen=True, eq=False, repr=False)(cls)
        cls.step = step
        RESULTS[step] = cls
        return cls

    return declare


class Result:
    """What every step result has beside its fields.

    Attributes
    ----------
    step : str
        The step it is the result of.
    artifact : object or None
        The artifact file it was read from or written to (the command line's store); None in memory.
    """

    step = None

    @classmethod
    def entries(cls, kind):
        """The dataclass fields of one kind of entry (:data:`DATASET` or :data:`ATTR`), in order."""
        return tuple(f for f in fields(cls) if f.metadata["entry"] == kind)

    @classmethod
    def from_parts(cls, datasets, attrs, artifact=None):
        """The result whose datasets and attributes are the two dicts (absent optional entries None).

        Raises KeyError when a required entry is missing or an entry is not declared.
        """
        cls._check_names(datasets, attrs)
        values = {f.name: value for f, value in cls._values(datasets, attrs, ATTR)}
        values.update({f.name: value for f, value in cls._values(datasets, attrs, DATASET)})
        out = cls(**values)
        object.__setattr__(out, "_present", frozenset(datasets) | frozenset(attrs))
        object.__setattr__(out, "artifact", artifact)
        return out

    @classmethod
    def lazily(cls, datasets, attrs, artifact=None):
        """The result over ``datasets``, a mapping that reads a dataset when it is first asked for.

        Its names are known without reading; each dataset is read on first use of its field, then kept.
        """
        cls._check_names(datasets, attrs)
        out = object.__new__(cls)
        for f, value in cls._values(datasets, attrs, ATTR):
            object.__setattr__(out, f.name, value)
        for f in cls.entries(DATASET):
            if f.name not in datasets:
                if not f.metadata["optional"]:
                    raise KeyError(f"the {cls.step} result lacks its dataset '{f.name}'")
                object.__setattr__(out, f.name, None)
        object.__setattr__(out, "_source", datasets)
        object.__setattr__(out, "_present", frozenset(datasets) | frozenset(attrs))
        object.__setattr__(out, "artifact", artifact)
        return out

    @classmethod
    def _values(cls, datasets, attrs, kind):
        """(field, value) of every entry of one kind; None for an absent optional one."""
        source = datasets if kind == DATASET else attrs
        for f in cls.entries(kind):
            if f.name in source:
                yield f, source[f.name]
            elif f.metadata["optional"]:
                yield f, None
            else:
                raise KeyError(f"the {cls.step} result lacks its {kind} '{f.name}'")

    @classmethod
    def _check_names(cls, datasets, attrs):
        for kind, names in ((DATASET, datasets), (ATTR, attrs)):
            unknown = set(names) - {f.name for f in cls.entries(kind)}
            if unknown:
                raise KeyError(f"the {cls.step} result declares no {kind} {sorted(unknown)}")

    def __getattr__(self, name):
        # reached only for a dataset of a lazy result not read yet (every other field is in __dict__)
        source = self.__dict__.get("_source")
        if source is None or name.startswith("_") or name not in source:
            raise AttributeError(name)
        value = source[name]
        object.__setattr__(self, name, value)
        return value

    def has(self, name):
        """Whether the entry ``name`` (a dataset or an attribute) was written, without reading it."""
        return name in self._present

    def shape_of(self, name):
        """The shape of a dataset, without reading it when it is not read yet."""
        if name not in self.__dict__ and hasattr(self.__dict__.get("_source"), "shape"):
            return tuple(self.__dict__["_source"].shape(name))
        return np.shape(getattr(self, name))

    @property
    def checksum(self):
        """The checksum of its artifact (None in memory)."""
        return None if self.artifact is None else self.artifact.checksum

    def attrs(self):
        """{name: value} of the attributes it holds."""
        return {f.name: getattr(self, f.name) for f in self.entries(ATTR) if self.has(f.name)}

    def as_dict(self):
        """{name: value} of every entry it holds, datasets (read, when lazy) and attributes."""
        return {f.name: getattr(self, f.name) for f in fields(self) if self.has(f.name)}

    def __repr__(self):
        shapes = ", ".join(f"{f.name}{self.shape_of(f.name)}" for f in self.entries(DATASET) if self.has(f.name))
        return f"<{type(self).__name__} {shapes}>"


@result_class("graph")
class GraphResult(Result):
    """The result of the graph step (graph.h5), and the facts derived from it."""

    unique_rows: np.ndarray = dataset("int", "m", "the input row kept for each distinct point")
    inverse: np.ndarray = dataset(
        "int", "n", "the distinct point of each input row (-1: dropped, graph.components: largest, or an outlier)"
    )
    labels: np.ndarray = dataset("int", "m", "component of each distinct point (0 = the largest)")
    knn_indices: np.ndarray = dataset("int", "m k", "k nearest neighbours (none of a precomputed graph)", optional=True)
    knn_distances: np.ndarray = dataset("float", "m k", "their distances", optional=True)
    graph_indptr: np.ndarray = dataset("int", "m+1", "symmetric proximity graph, CSR")
    graph_indices: np.ndarray = dataset("int", "e", "symmetric proximity graph, CSR")
    graph_data: np.ndarray = dataset("float", "e", "symmetric proximity graph, CSR: edge lengths")
    gram: np.ndarray = dataset(
        "float", "m m", "centred Gram matrix of the distinct points (huge D only)", optional=True
    )
    landmark_rows: np.ndarray = dataset(
        "int", "l", "landmark mode: the input rows the graph is built on", optional=True
    )
    outlier: np.ndarray = dataset(
        "int",
        "n",
        "1 where the input row lies off the manifold (graph.outliers): left out of the graph (inverse -1)",
        optional=True,
    )
    denoised: np.ndarray = dataset(
        "float",
        "m p",
        "noisy data: the distinct points projected onto their manifold (graph.denoise), on which every later stage measures lengths; in principal coordinates (p of them) where those were taken",
        optional=True,
    )
    principal_mean: np.ndarray = dataset(
        "float", "D", "noisy huge-D data: the mean of the distinct points", optional=True
    )
    principal_basis: np.ndarray = dataset(
        "float",
        "D p",
        "noisy huge-D data: the principal directions above the noise; a point's principal coordinates are (x - principal_mean) @ principal_basis",
        optional=True,
    )
    n_input: int = attr("input rows")
    n_points: int = attr("distinct points")
    n_duplicates: int = attr("merged rows")
    n_edges: int = attr("graph edges")
    component_sizes: list = attr("sizes of the graph's components, largest first")
    k: int = attr("the valence used")
    default_K: int = attr("the K a null neighborhoods.K means")
    noise_level: float = attr("noise share of the 90th percentile of the quadratic patch fits' residual fractions")
    denoise_patch: int = attr("points per patch of the projection (0: not projected)", optional=True)
    noise_sigma: float = attr("the noise sigma measured for the projection (NaN: not projected)", optional=True)
    placement_patch: int = attr(
        "points per patch new points are projected onto before placement (0: none)", optional=True
    )
    ambient_dim: int = attr("D")
    landmarks: int = attr("landmark mode: number of landmarks", optional=True)
    n_data: int = attr("landmark mode: input rows, landmarks or not", optional=True)
    n_outliers: int = attr("input rows left out as outliers (graph.outliers)", optional=True)
    outliers: str = attr(
        "graph.outliers: what the solve makes of their rows (place, nan; keep: none found)", optional=True
    )
    metric: str = attr("graph.metric: 'precomputed' when the data were a distance graph", optional=True)

    @property
    def precomputed(self):
        """Whether the data were a distance graph (``graph.metric: precomputed``), not points."""
        return self.metric == "precomputed"

    @functools.cached_property
    def noisy(self):
        """The noisy policy of its points (:func:`sakecli.core.policy.embeds_as_noisy`)."""
        from ..policy import embeds_as_noisy

        return embeds_as_noisy(self.noise_level, self.has("denoised"))

    @functools.cached_property
    def proximity_graph(self):
        """The (m, m) CSR proximity graph of the distinct points."""
        from .graph import graph_from_arrays

        return graph_from_arrays(self.graph_indptr, self.graph_indices, self.graph_data)

    def points(self, X):
        """(m, D) the distinct points lengths were measured on: projected when this step denoised them.

        Parameters
        ----------
        X : (n, D) array, the input rows (``unique_rows`` index them, in landmark mode too)
        """
        return self.denoised if self.has("denoised") else np.asarray(X[self.unique_rows])


@result_class("neighborhoods")
class NeighborhoodsResult(Result):
    """The result of the neighborhoods step (neighborhoods.h5)."""

    index: np.ndarray = dataset("int", "n m", "geodesic neighborhoods, column 0 the point (m = K + 1)")
    distance: np.ndarray = dataset("float", "n m", "their graph distances")
    K: int = attr("the neighborhood size used")


@result_class("local")
class LocalResult(Result):
    """The result of the local step (local.h5)."""

    Y: np.ndarray = dataset("float", "n m d", "local MDS coordinates")
    basis: np.ndarray = dataset("float", "n m-1 d", "affine-kernel basis")
    rank: np.ndarray = dataset("int", "n", "rank of each edge matrix")
    mds_residual: np.ndarray = dataset("float", "n", "residual of each local MDS")
    n_degenerate: int = attr("neighborhoods of rank < dim")
    n_pairs_without_local_path: int = attr("pairs with no path inside their neighborhood")
    mean_mds_residual: float = attr("mean of mds_residual")


@result_class("assemble")
class AssembleResult(Result):
    """The result of the assemble step (assemble.h5)."""

    data: np.ndarray = dataset("float", "nnz", "Q, CSR")
    indices: np.ndarray = dataset("int", "nnz", "Q, CSR")
    indptr: np.ndarray = dataset("int", "n+1", "Q, CSR")
    shape: np.ndarray = dataset("int", "2", "Q's shape")
    nnz: int = attr("stored entries of Q")

    @functools.cached_property
    def Q(self):
        """The (m, m) CSR global quadratic form Q (§2.5)."""
        import scipy.sparse as sp

        return sp.csr_matrix((self.data, self.indices, self.indptr), shape=tuple(self.shape))


@result_class("solve")
class SolveResult(Result):
    """The result of the solve step (embedding.h5)."""

    Z: np.ndarray = dataset("float", "r d", "the embedding, one row per input row that gets a coordinate")
    input_rows: np.ndarray = dataset("int", "r", "those input rows (all unless graph.components: largest)")
    eigenvalues: np.ndarray = dataset("float", "modes", "the lowest eigenvalues of Q v = lambda N v")
    eigenvectors: np.ndarray = dataset("float", "m modes", "their eigenvectors, one row per distinct point")
    metric: np.ndarray = dataset("float", "* *", "the selection metric of the chosen modes")
    metric_spectrum: np.ndarray = dataset("float", "*", "its eigenvalues")
    mds_residual: np.ndarray = dataset("float", "r", "local MDS residual of each row's point")
    relative_position_error: np.ndarray = dataset("float", "r", "affine error of each neighborhood in Z")
    distortion: np.ndarray = dataset("float", "r", "self-check: distortion of each point's local map")
    truth: np.ndarray = dataset("float", "r *", "the ground truth, when the data have one", optional=True)
    names: np.ndarray = dataset("bytes", "r", "point names (images: file names)", optional=True)
    landmark_rows: np.ndarray = dataset(
        "int", "l", "landmark mode: the input rows solved for (the others placed)", optional=True
    )
    nearest_landmark: np.ndarray = dataset(
        "int", "r", "landmark mode: each row's nearest distinct landmark (the graph's points)", optional=True
    )
    n_solves: int = attr("factor solves of the eigensolver")
    factorization: str = attr("the factorization used")
    metric_residual: float = attr("residual of the metric fit")
    selection_ambiguity: float = attr("mu_{d+1} / mu_d")
    modes: int = attr("eigenvectors searched")
    spectral_gap: float = attr("lambda_{d+1} / lambda_d")
    selected_modes: str = attr(
        "'first' or 'metric' (the spectral start), or 'geodesic' (the finish's start from the graph's geodesic "
        "distances, core/geodesic.py)"
    )
    mean_mds_residual: float = attr("mean local MDS residual")
    mean_relative_position_error: float = attr("mean of relative_position_error")
    check_distortion: float = attr("self-check: median distortion")
    check_folded: float = attr("self-check: folded fraction")
    check_foreign: float = attr("self-check: fraction with foreign neighbours")
    check_local_residual: float = attr("self-check: local residual")
    check_failures: list = attr("self-check failures (empty: passed)")
    suggested_neighbors: list = attr("(k, K) pairs to try after a failed self-check")
    affine_error: float = attr("against the ground truth", optional=True)
    rigid_error: float = attr("against the ground truth", optional=True)
    image_folder: str = attr("the images' folder, for the thumbnails of sake plot", optional=True)
    landmarks: int = attr("landmark mode: number of landmarks", optional=True)
    n_snapped: int = attr("landmark mode: rows placed at a landmark they equal", optional=True)
    n_outliers: int = attr("rows left out of the solve as outliers, placed or NaN (graph.outliers)", optional=True)
    edge_stretch: float = attr(
        "a precomputed graph: median relative change of its edge lengths in Z (core/precomputed.py)", optional=True
    )
    spectral_failures: list = attr(
        "the geodesic start kept (selected_modes 'geodesic'): the self-check failures of the spectral start's "
        "output, which the (k, K) retry compares",
        optional=True,
    )
    spectral_distortion: float = attr(
        "the geodesic start kept: the median distortion of the spectral start's output", optional=True
    )

    @property
    def retry_failures(self):
        """The self-check failures the (k, K) retry judges this result by: the spectral start's output's."""
        return self.check_failures if self.spectral_failures is None else self.spectral_failures

    @property
    def retry_distortion(self):
        """The median distortion the (k, K) retry breaks ties by: the spectral start's output's."""
        return self.check_distortion if self.spectral_distortion is None else self.spectral_distortion


@result_class("transform")
class TransformResult(Result):
    """New points placed in a fitted run's embedding (``sake transform``, transform.h5)."""

    Z: np.ndarray = dataset("float", "n d", "coordinates of the new points")
    neighbors: np.ndarray = dataset("int", "n *", "their neighborhoods among the training points")
    weights: np.ndarray = dataset("float", "n *", "the weights of the affine placement")
    mds_residual: np.ndarray = dataset("float", "n", "local MDS residual of each new neighborhood")
    snapped: np.ndarray = dataset("int", "n", "1 where a new point equals a training point")
    truth: np.ndarray = dataset("float", "n *", "the new points' ground truth, when given", optional=True)
    n_points: int = attr("new points")
    n_snapped: int = attr("new points equal to a training point")
    k: int = attr("the fit's k")
    K: int = attr("the fit's K")
    run: str = attr("the fitted run's folder")
    data: str = attr("the new points' file")
    affine_error_training_frame: float = attr("error in the affine frame fitted on the training points", optional=True)
    affine_error: float = attr("against the new points' ground truth", optional=True)
