"""One function per stage: read artifacts -> core step -> write one artifact.

Freshness works like make, on content: a stage is fresh when its artifact
exists, verifies against its checksum, was written by this package version,
its recorded inputs (data fingerprint, input artifacts' checksums) equal the
current ones, and it carries the stage's current hash (:meth:`Run.config_hash`:
the resolved values of the keys it declares in :data:`STAGE_TABLE`, its code
fingerprint, its inputs' checksums and hashes).
"""

import contextlib
import fcntl
import functools
import importlib.util
import os
import sys
import time
from dataclasses import dataclass

import numpy as np

from . import __version__
from .artifacts import (SCHEMAS, Artifact, ArtifactWriter, artifact_path, check_target, is_regular_file,
                        read_artifact, read_provenance, remove_own_temps, same_file, temp_path, write_artifact)
from .config import config_hash, config_values
from .core import landmarks as _landmarks
from .core import pipeline
from .core.local import LocalProblem, local_cpu_seconds, neighborhoods_per_call, unfold_chunk
from .core.quality import affine_error, rigid_error
from .core.solve import cholmod_available
from .data.loaders import data_fingerprint, load_data
from .data.sources import is_source
from .digest import file_digest
from .engine import check_scheduler, in_order, is_distributed, make_engine
from .errors import ArtifactError, DataError, SakeError
from .params import check_settings, word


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
        hash, which is part of its own (see :meth:`Run.config_hash`).
    code : tuple of str
        Modules whose source is the stage's code fingerprint.
    schema : str
        Name of its artifact schema in :data:`sakecli.artifacts.SCHEMAS`.
    """

    name: str
    inputs: tuple
    params: tuple
    code: tuple
    schema: str


_DATA_KEYS = ("data.path", "data.dataset", "data.truth", "data.variable", "data.images", "data.generator",
              "data.params", "data.n", "data.seed", "data.noise")

#: the stages, in order; each reads only "data" and the stages before it
STAGE_TABLE = (
    # the graph of the landmarks when solve.landmarks selects a subset (sakecli/core/landmarks.py)
    Stage("graph", ("data",), _DATA_KEYS + ("dim", "graph.k", "graph.algorithm", "graph.components",
                                            "graph.denoise", "solve.landmarks"),
          ("sakecli.core.graph", "sakecli.core.denoise", "sakecli.core.local", "sakecli.core.pipeline",
           "sakecli.core.landmarks",
           "sakecli.data.loaders", "sakecli.data.sources", "sakecli.data.generators", "sakecli.stages"), "graph"),
    Stage("neighborhoods", ("graph",), ("neighborhoods.K",),
          ("sakecli.core.neighborhoods", "sakecli.core.dijkstra", "sakecli.core.native", "sakecli.core.pipeline",
           "sakecli.stages"),
          "neighborhoods"),
    Stage("local", ("data", "graph", "neighborhoods"), ("local.correction", "local.smooth"),
          ("sakecli.core.local", "sakecli.core.local_kernels", "sakecli.core.native", "sakecli.core.pipeline",
           "sakecli.engine", "sakecli.stages"), "local"),
    Stage("assemble", ("neighborhoods", "local"), (),
          ("sakecli.core.assemble", "sakecli.core.assemble_kernels", "sakecli.core.pipeline", "sakecli.stages"),
          "assemble"),
    Stage("solve", ("data", "graph", "neighborhoods", "local", "assemble"),
          ("solve.rescale", "solve.modes", "solve.tol", "solve.seed", "solve.method", "solve.warm_start"),
          ("sakecli.core.solve", "sakecli.core.assemble", "sakecli.core.isometric", "sakecli.core.selfcheck",
           "sakecli.core.embed", "sakecli.core.quality", "sakecli.core.pipeline", "sakecli.core.landmarks",
           "sakecli.core.transform", "sakecli.core.denoise", "sakecli.core.precomputed", "sakecli.engine",
           "sakecli.stages"), "solve"),
)

#: config keys that change no result bit, with the reason
NEUTRAL = {
    "output": "where the artifacts go",
    "local.chunk_size": "neighborhoods (and placed points) per batch; each is computed alone",
    "engine.kind": "where the local and placement chunks run; the same chunks and arithmetic everywhere",
    "engine.workers": "how many processes run the chunks",
    "engine.scheduler": "which cluster runs the chunks",
}

STAGES = tuple(s.name for s in STAGE_TABLE)
STAGE = {s.name: s for s in STAGE_TABLE}

#: what each stage reads ("data" is the input data itself)
INPUTS = {s.name: s.inputs for s in STAGE_TABLE}


#: stages whose artifact is written chunk by chunk while it is computed
STREAMED = ("local",)

#: stages print what they start on inputs at least this large (they take seconds or more)
LARGE = 50000

#: the local stage says what it costs when its estimate (core.local.local_cpu_seconds) is above this
LONG_LOCAL_SECONDS = 600


def config_value(cfg, key):
    """The value of a dotted config key, e.g. ``config_value(cfg, "graph.k")``."""
    node = cfg
    for part in key.split("."):
        node = node[part]
    return node


@functools.lru_cache(maxsize=None)
def module_digest(name):
    """blake2b of a module's source file, read once per process (without importing it)."""
    spec = importlib.util.find_spec(name)
    if spec is None or not spec.origin or not os.path.isfile(spec.origin):
        raise KeyError(f"no source for module {name}")
    return file_digest(spec.origin)


def code_fingerprint(stage):
    """Hash of the source of the modules a stage runs: editing any of them makes the stage stale.

    ``stage`` is a name in :data:`STAGE_TABLE` or a :class:`Stage`.
    """
    modules = stage.code if isinstance(stage, Stage) else STAGE[stage].code
    return config_hash(*[(name, module_digest(name)) for name in modules])


class Reporter:
    """Messages and progress on stderr, silent when quiet."""

    def __init__(self, quiet=False, stream=None):
        self.quiet = quiet
        self.stream = stream or sys.stderr
        self._last = 0.0

    def log(self, message):
        if not self.quiet:
            print(message, file=self.stream, flush=True)

    def warn(self, message):
        """A warning about the result: printed even when quiet."""
        print(f"  warning: {message}", file=self.stream, flush=True)

    def progress(self, label, every=2.0):
        """A ``progress(done, total)`` callable printing at most every ``every`` seconds."""
        start = time.perf_counter()
        self._last = start

        def report(done, total):
            now = time.perf_counter()
            if self.quiet or (now - self._last < every and done < total):
                return
            if now - start < every and done >= total:
                return  # quick loops print nothing
            self._last = now
            print(f"  {label}: {done}/{total} ({100.0 * done / max(total, 1):.0f}%, {now - start:.1f} s)",
                  file=self.stream, flush=True)

        return report


#: the modules of compiled kernels every embedding runs (sakecli/core/)
KERNEL_MODULES = ("dijkstra", "local_kernels", "assemble_kernels")


def kernels_compiled():
    """True when numba's on-disk cache holds the compiled kernels of every module in :data:`KERNEL_MODULES`."""
    import glob

    from . import core

    folders = [os.path.join(os.path.dirname(core.__file__), "__pycache__")]
    if os.environ.get("NUMBA_CACHE_DIR"):
        folders.append(os.environ["NUMBA_CACHE_DIR"])
    return all(any(glob.glob(os.path.join(f, "**", f"{name}.*.nbi"), recursive=True) for f in folders)
               for name in KERNEL_MODULES)


def announce_compilation(reporter):
    """Say once, on a fresh install, that the first stage times include compiling the kernels."""
    if not kernels_compiled():
        reporter.log("  first run: compiling the numerical kernels (numba, about 20 s, cached afterwards); "
                     "this run's stage times include it")


class Run:
    """The stages of one config, with freshness checks and a per-run cache of verified artifacts."""

    def __init__(self, cfg, reporter=None):
        self.cfg = cfg
        self.output = cfg["output"]
        self.reporter = reporter or Reporter()
        self._fingerprint = None
        self._dataset = None
        self._duplicates = None
        self._landmarks = None
        self._status = {}
        self._hashes = {}
        self._cache = {}

    # -- inputs ----------------------------------------------------------
    def fingerprint(self):
        if self._fingerprint is None:
            self._fingerprint = data_fingerprint(self.cfg["data"])
        return self._fingerprint

    def dataset(self):
        if self._dataset is None:
            ds = load_data(self.cfg["data"], lazy=None)  # a large point file stays in it (sakecli/data/sources.py)
            if is_source(ds.X) and _landmarks.resolve_landmarks(self.cfg["solve"]["landmarks"], ds.X.shape[0],
                                                               self.cfg["dim"]) is None:
                ds.X = np.asarray(ds.X)  # the full solve holds every point
            self._dataset = ds
            self._fingerprint = self._dataset.fingerprint
        return self._dataset

    def landmark_count(self):
        """The number of landmarks ``solve.landmarks`` resolves to on this data, or None for the full solve."""
        return _landmarks.resolve_landmarks(self.cfg["solve"]["landmarks"], self.dataset().X.shape[0],
                                            self.cfg["dim"])

    def landmark_rows(self):
        """The rows the landmark solve embeds (:mod:`sakecli.core.landmarks`), or None for the full solve."""
        if self._landmarks is None:
            X = self.dataset().X
            count = self.landmark_count()
            rows = None if count is None else _landmarks.select_landmarks(X, count, _landmarks.SELECTION_SEED)
            self._landmarks = (rows,)
        return self._landmarks[0]

    def graph_points(self):
        """The points the graph stage embeds: the data, or its landmarks."""
        rows = self.landmark_rows()
        return self.dataset().X if rows is None else self.dataset().X[rows]

    def duplicates(self):
        """(unique_rows, inverse) of the rows of :meth:`graph_points`, computed once per run."""
        if self._duplicates is None:
            self._duplicates = pipeline._graph.merge_duplicates(self.graph_points())
        return self._duplicates

    def path(self, stage):
        return artifact_path(self.output, stage)

    def resolved(self, key):
        """The value of a config key as the stage that declares it uses it (defaults resolved).

        Defaults taken from an input artifact (``neighborhoods.K`` from the
        graph) need that input fresh.
        """
        value = config_value(self.cfg, key)
        if key == "neighborhoods.K" and value is None:
            return int(self.load("graph").attrs["default_K"])
        if key == "solve.landmarks" and value == "auto":  # the count, or none, that auto means on this data
            count = self.landmark_count()
            return "none" if count is None else count
        if key == "solve.modes" and value is None:
            return pipeline.default_modes(self.cfg["dim"])
        if key == "solve.method" and value == "auto":
            return "auto: cholmod" if cholmod_available() else "auto: superlu"
        return value

    def config_hash(self, stage):
        """The hash a fresh artifact of ``stage`` carries.

        It covers the stage's resolved parameters, the fingerprint of its code,
        and for each input the data fingerprint, or the input artifact's
        checksum and hash; so a change upstream reaches every later stage.
        All inputs must be fresh.
        """
        if stage not in self._hashes:
            inputs = {name: self.fingerprint() if name == "data" else (self.load(name).checksum,
                                                                         self.config_hash(name))
                      for name in INPUTS[stage]}
            params = {key: self.resolved(key) for key in STAGE[stage].params}
            self._hashes[stage] = config_hash(stage, params, code_fingerprint(stage), inputs)
        return self._hashes[stage]

    # -- freshness ---------------------------------------------------------
    def status(self, stage):
        """(state, reason) with state in 'fresh', 'missing', 'stale', 'corrupt'."""
        if stage in self._status:
            return self._status[stage]
        result = self._compute_status(stage)
        self._status[stage] = result
        return result

    def _compute_status(self, stage):
        path = self.path(stage)
        if not os.path.exists(path):
            return "missing", f"{os.path.basename(path)} does not exist"
        try:
            prov = read_provenance(path)
        except ArtifactError as exc:
            return "corrupt", str(exc)
        if prov["stage"] != stage:
            return "corrupt", f"{path} was written by stage '{prov['stage']}'"
        if prov["version"] != __version__:
            return "stale", f"written by sakecli {prov['version']}"
        for name in INPUTS[stage]:
            if name == "data":
                current = self.fingerprint()
            else:
                state, _ = self.status(name)
                if state != "fresh":
                    return "stale", f"its input {name} is {state}"
                current = self.load(name).checksum
            if prov["inputs"].get(name) != current:
                return "stale", "the data changed" if name == "data" else f"its input {name} changed"
        if prov["config_hash"] != self.config_hash(stage):
            return "stale", "its config or code changed"
        try:
            self.load(stage)
        except ArtifactError as exc:
            return "corrupt", str(exc)
        return "fresh", "up to date"

    def load(self, stage):
        """The verified artifact of a stage (cached for this run)."""
        if stage not in self._cache:
            self._cache[stage] = read_artifact(self.path(stage), stage)
        return self._cache[stage]

    def require_inputs(self, stage):
        """Checksums of a stage's inputs; raise a clear error when one is not fresh."""
        inputs = {}
        for name in INPUTS[stage]:
            if name == "data":
                inputs[name] = self.fingerprint()
                continue
            state, reason = self.status(name)
            if state != "fresh":
                raise ArtifactError(f"stage '{stage}' needs a fresh {SCHEMAS[name].file}, which is {state} "
                                    f"({reason}); run `sake {name} CONFIG` first, or `sake run CONFIG`")
            inputs[name] = self.load(name).checksum
        return inputs

    def preflight(self):
        """Check the data against the config before anything is written (clear errors, exit 2)."""
        X = self.dataset().X
        if self.landmark_rows() is not None and self.cfg["graph"]["components"] == "largest":
            raise DataError("solve.landmarks places every point, and graph.components: largest leaves some "
                            "without a coordinate; set graph.components to each or refuse, or solve.landmarks "
                            "to none")
        # the rules between the parameters and the data, shared with the estimator (sakecli/params.py)
        check_settings(config_values(self.cfg), n=self.duplicates()[0].size, D=X.shape[1])
        if self.cfg["engine"]["scheduler"]:
            check_scheduler(self.cfg["engine"]["scheduler"])  # a Dask scheduler answers, or exit 2 now
        self.check_targets()

    def input_files(self):
        """{path: description} of the files this run reads (never to be written over)."""
        data = self.cfg["data"]
        files = {}
        if data.get("path"):
            files[data["path"]] = "the data file (data.path)"
        if data.get("images"):
            files[data["images"]] = "the image folder (data.images)"
            files[os.path.join(data["images"], "truth.npy")] = "the images' ground truth"
        return files

    def check_targets(self):
        """Refuse before anything is written when an artifact's name holds an input or a foreign file."""
        inputs = self.input_files()
        for stage in STAGES:
            path = self.path(stage)
            for other, what in inputs.items():
                if same_file(path, other):
                    raise DataError(f"{what} '{other}' is the output folder's {SCHEMAS[stage].file}, which "
                                    f"the {stage} stage writes; move the data or choose another output folder")
            check_target(path)

    # -- execution -------------------------------------------------------
    def execute(self, stage):
        """Run one stage from its (fresh) inputs and write its artifact."""
        inputs = self.require_inputs(stage)
        path = self.path(stage)
        if stage in STREAMED:
            # written chunk by chunk as it is computed; read back (verified) when a later stage needs it
            with ArtifactWriter(path, stage) as writer:
                attrs = getattr(self, f"_run_{stage}")(writer)
                writer.commit(attrs, self.config_hash(stage), inputs)
            self._cache.pop(stage, None)
        else:
            datasets, attrs = getattr(self, f"_run_{stage}")()
            digest = write_artifact(path, stage, datasets, attrs, self.config_hash(stage), inputs)
            prov = {"stage": stage, "version": __version__, "config_hash": self.config_hash(stage),
                    "inputs": inputs, "checksum": digest}
            self._cache[stage] = Artifact(path, stage, datasets, attrs, prov)
        # everything downstream must be re-evaluated
        self._status = {s: v for s, v in self._status.items() if STAGES.index(s) < STAGES.index(stage)}
        self._hashes = {s: v for s, v in self._hashes.items() if STAGES.index(s) <= STAGES.index(stage)}
        self._status[stage] = ("fresh", "just written")
        return self.load(stage)

    def _points(self):
        """The distinct points the embedding measures lengths on: projected when the graph stage denoised them."""
        g = self.load("graph")
        return g["denoised"] if "denoised" in g.datasets else self.dataset().X[g["unique_rows"]]

    @staticmethod
    def _noisy_policy(g):
        """:func:`pipeline.embeds_as_noisy` of a graph artifact."""
        return pipeline.embeds_as_noisy(g.attrs["noise_level"], "denoised" in g.datasets)

    def _graph(self):
        g = self.load("graph")
        return pipeline.graph_from_arrays(g["graph_indptr"], g["graph_indices"], g["graph_data"])

    def _run_graph(self):
        ds = self.dataset()
        gcfg = self.cfg["graph"]
        landmarks = self.landmark_rows()
        X = self.graph_points()
        if landmarks is not None:
            self.reporter.log(f"  landmark mode: {landmarks.size} of {ds.X.shape[0]} points embedded, the others "
                              f"placed from them (solve.landmarks)")
        if X.shape[0] >= LARGE:
            self.reporter.log(f"  nearest neighbours of {X.shape[0]} points in R^{X.shape[1]}")
        duplicates = self.duplicates()
        distinct = duplicates[0]
        gram = None  # huge D, few points: one Gram matrix serves the kNN, the noise level and the local stage
        if pipeline.use_global_gram(distinct.size, ds.X.shape[1]):
            gram = pipeline._local.centred_gram(X[distinct])
        d = self.cfg["dim"]
        # neighborhoods.K is not read here: the graph records the default K, the neighborhoods stage decides
        k, default_K, noise, knn = gcfg["k"], None, None, None
        if k is None:
            k, default_K, noise, knn = pipeline.resolve_neighbors(X[distinct], d, None, None, gcfg["algorithm"],
                                                                  gram=gram, distinct=True, return_knn=True,
                                                                  denoise=gcfg["denoise"])
        res = pipeline.step_graph(X, k, gcfg["algorithm"], gcfg["components"], gram=gram, d=d,
                                  duplicates=duplicates, measure_noise=noise is None, knn=knn, noise=noise,
                                  denoise=gcfg["denoise"])
        noise = res.pop("noise")
        points, patch, sigma = res.pop("points"), res.pop("denoise_patch"), res.pop("noise_sigma")
        placement = res.pop("placement_patch")
        if default_K is None:
            default_K = pipeline.default_geodesic_K(k, pipeline.embeds_as_noisy(noise, points is not None), d,
                                                    distinct.size)
        K = self.cfg["neighborhoods"]["K"] or default_K
        projected = (f", projected onto the manifold (patches of {patch} points, noise sigma {sigma:.2g})"
                     if points is not None else "")
        self.reporter.log(f"  noise level {noise:.1e} ({'noisy' if pipeline.is_noisy(noise) else 'clean'}"
                          f"{projected}): k = {k}, K = {K}")
        if points is not None:
            res["denoised"] = points
        if res["gram"] is None:
            res.pop("gram")
        G = res.pop("graph")
        sizes = res.pop("component_sizes")
        pipeline._neighborhoods.check_neighborhood_size(K, self.cfg["dim"])
        n, m = X.shape[0], res["unique_rows"].size
        n_dup = n - int(np.unique(res["inverse"][res["inverse"] >= 0]).size) - int(np.sum(res["inverse"] < 0))
        if n_dup:
            self.reporter.log(f"  merged {n_dup} duplicate points; every input row keeps a coordinate")
        if len(sizes) > 1 and gcfg["components"] == "largest":
            self.reporter.warn(f"the graph has {pipeline._graph.describe_components(sizes)}: embedding only the "
                               f"largest; the other points get no coordinate")
        elif len(sizes) > 1:
            self.reporter.warn(word(pipeline.disconnected_warning(k, sizes), "config"))
        res.update(graph_indptr=G.indptr.astype(np.int64), graph_indices=G.indices.astype(np.int64),
                   graph_data=G.data)
        extra = {}
        if landmarks is not None:  # rows of the data from here on; inverse stays over the landmarks
            res["unique_rows"] = landmarks[res["unique_rows"]]
            res["landmark_rows"] = landmarks
            extra = {"landmarks": int(landmarks.size), "n_data": int(ds.X.shape[0])}
        return res, {**extra, "n_input": n, "n_points": m, "n_duplicates": n_dup, "n_edges": int(G.nnz // 2),
                     "component_sizes": [int(c) for c in sizes], "k": k, "default_K": default_K, "noise_level": noise,
                     "denoise_patch": int(patch), "noise_sigma": float(sigma), "placement_patch": int(placement),
                     "ambient_dim": int(ds.X.shape[1])}

    def _run_neighborhoods(self):
        K = self.resolved("neighborhoods.K")
        graph = self._graph()
        if graph.shape[0] >= LARGE:
            self.reporter.log(f"  bounded Dijkstra from {graph.shape[0]} points (K = {K})")
        res = pipeline.step_neighborhoods(graph, K, pad_small=self.cfg["graph"]["components"] == "each")
        small = pipeline.small_components(res["index"], self.load("graph")["labels"], K)
        if small:
            self.reporter.warn(word(pipeline.small_components_warning(small, K), "config"))
        return res, {"K": K}

    def _run_local(self, writer):
        index = self.load("neighborhoods")["index"]
        lcfg = self.cfg["local"]
        d = self.cfg["dim"]
        n, m = index.shape
        g = self.load("graph")
        gram = g.datasets.get("gram")
        shapes = {name: SCHEMAS["local"].layout(name, n=n, m=m, d=d) for name in SCHEMAS["local"].required}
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
            self.reporter.log(f"  note: the local stage is O(n K^3): about {cpu / 60:.0f} CPU-minutes for {n} "
                              f"neighbourhoods of K + 1 = {m} points; a smaller neighborhoods.K costs far less "
                              f"(the default here is {int(g.attrs['default_K'])})")
        ecfg = self.cfg["engine"]
        if gram is None and is_distributed(ecfg["kind"], ecfg["scheduler"]):
            # the neighbourhoods as chunked tasks (a precomputed Gram matrix stays here: it is n x n)
            problem = LocalProblem(self._points(), self._graph(), d, lcfg["correction"], lcfg["smooth"])
            pipeline._neighborhoods.check_neighborhood_size(m - 1, d)
            self.reporter.log(f"  unfolding {n} neighborhoods on {self._engine_where()}")
            bounds = _landmarks.chunk_bounds(n, neighborhoods_per_call(lcfg["chunk_size"], m))
            with make_engine(ecfg["kind"], ecfg["workers"], ecfg["scheduler"]) as engine:
                engine.map_chunks(unfold_chunk, index, bounds, problem,
                                  in_order(lambda i, res: sink(*bounds[i], res)), self.reporter.progress("local"))
        else:
            pipeline.step_local(self._points() if gram is None else None, index, self._graph(), d,
                                lcfg["correction"], lcfg["chunk_size"], self.reporter.progress("local"),
                                lcfg["smooth"], gram, sink=sink)
        if totals["n_degenerate"]:
            self.reporter.log(f"  {totals['n_degenerate']} degenerate neighborhoods (rank < dim): they constrain "
                              f"fewer directions")
        return {"n_degenerate": totals["n_degenerate"], "n_pairs_without_local_path": totals["n_disc"],
                "mean_mds_residual": totals["residual"] / max(n, 1)}

    def _run_assemble(self):
        index = self.load("neighborhoods")["index"]
        if index.shape[0] >= LARGE:
            self.reporter.log(f"  assembling Q from {index.shape[0]} neighborhoods of {index.shape[1]} points")
        Q = pipeline.step_assemble(index, self.load("local")["basis"])
        return {"data": Q.data, "indices": Q.indices.astype(np.int64), "indptr": Q.indptr.astype(np.int64),
                "shape": np.asarray(Q.shape, np.int64)}, {"nnz": int(Q.nnz)}

    def _solver_progress(self, every=2.0):
        """Eigensolver events -> stderr lines (the factorization used, then solve counts every few seconds)."""
        last = [time.perf_counter()]

        def report(event, value):
            now = time.perf_counter()
            if event == "factorized":
                self.reporter.log(f"  factorized with {value}; Lanczos iterations")
                last[0] = now
            elif now - last[0] >= every:
                self.reporter.log(f"  eigensolve: {value} factor solves")
                last[0] = now

        return report

    def _warm_start(self, n):
        """Start vector from the previous embedding.h5 when solve.warm_start is on (None otherwise)."""
        if not self.cfg["solve"]["warm_start"] or not os.path.exists(self.path("solve")):
            return None
        try:
            old = read_artifact(self.path("solve"), "solve")["eigenvectors"]
        except ArtifactError:
            return None
        if old.shape[0] != n:
            return None
        self.reporter.log("  eigensolver started from the previous embedding")
        return old.sum(axis=1)

    def _suggested_neighbors(self):
        """Other (k, K) pairs to try after a failed self-check (core.embed.neighbor_candidates)."""
        from .core.embed import neighbor_candidates

        g = self.load("graph")
        used = (int(g.attrs["k"]), int(self.load("neighborhoods").attrs["K"]))
        n = int(g.attrs["n_points"])
        pairs = neighbor_candidates(self.cfg["dim"], self._noisy_policy(g))
        return [list(p) for p in pairs if tuple(p) != used and p[1] < n]

    def _engine_where(self):
        """Where the engine section runs chunks, in words."""
        ecfg = self.cfg["engine"]
        if not is_distributed(ecfg["kind"], ecfg["scheduler"]):
            return "this process"
        if ecfg["scheduler"]:
            return f"the Dask scheduler {ecfg['scheduler']}"
        return f"a local Dask cluster of {ecfg['workers']} workers"

    def _place_from_landmarks(self, Z_landmarks, datasets):
        """Landmark mode: every input row placed from the landmark embedding (core/landmarks.py).

        ``datasets`` (over the landmarks) become datasets over every row: Z and
        mds_residual from the placement, relative_position_error and distortion
        of the landmark solve at the landmarks' rows (NaN elsewhere), and
        landmark_rows.  Returns (the rows, i.e. all, and the attributes).
        """
        g = self.load("graph")
        X = self.dataset().X
        n, d = X.shape[0], self.cfg["dim"]
        landmark_rows = g["landmark_rows"]
        k, K = int(g.attrs["k"]), int(self.load("neighborhoods").attrs["K"])
        K_place = _landmarks.placement_neighbors(k, K, self._noisy_policy(g))
        fit = _landmarks.LandmarkFit(self._points(), self._graph(), Z_landmarks, k, K_place, d,
                                     self.cfg["local"]["correction"], self.cfg["local"]["smooth"],
                                     self.cfg["graph"]["algorithm"], int(g.attrs.get("placement_patch", 0)))
        ecfg = self.cfg["engine"]
        self.reporter.log(f"  placing {n} points from {landmark_rows.size} landmarks ({self._engine_where()})")
        with make_engine(ecfg["kind"], ecfg["workers"], ecfg["scheduler"]) as engine:
            placed = _landmarks.place_points(X, fit, self.cfg["local"]["chunk_size"], engine,
                                             self.reporter.progress("placement"), source=self.dataset().source)
        _landmarks.keep_landmark_coordinates(placed, landmark_rows, Z_landmarks, g["inverse"])
        on_landmarks = {}
        for name in ("relative_position_error", "distortion"):
            full = np.full(n, np.nan)
            full[landmark_rows] = datasets[name]
            on_landmarks[name] = full
        datasets.update(Z=placed["Z"], input_rows=np.arange(n), mds_residual=placed["mds_residual"],
                        landmark_rows=landmark_rows, **on_landmarks)
        return np.arange(n), {"landmarks": int(landmark_rows.size), "n_snapped": int(placed["snapped"].sum())}

    def _run_solve(self):
        import scipy.sparse as sp

        a = self.load("assemble")
        Q = sp.csr_matrix((a["data"], a["indices"], a["indptr"]), shape=tuple(a["shape"]))
        loc = self.load("local")
        index = self.load("neighborhoods")["index"]
        scfg = self.cfg["solve"]
        labels = self.load("graph")["labels"]
        v0 = self._warm_start(Q.shape[0]) if labels.max() == 0 else None
        self.reporter.log(f"  factorizing Q ({Q.shape[0]} x {Q.shape[0]}, {Q.nnz} nonzeros)")
        res = pipeline.step_solve_components(Q, index, loc["Y"], loc["basis"], self.cfg["dim"], labels,
                                             rescale=scfg["rescale"], seed=scfg["seed"],
                                             tol=scfg["tol"], v0=v0, modes=scfg["modes"], method=scfg["method"],
                                             progress=self._solver_progress(), mds_residual=loc["mds_residual"])
        g = self.load("graph")
        inverse = g["inverse"]
        rows = np.flatnonzero(inverse >= 0)  # input rows that get a coordinate (all unless components: largest)
        inverse = inverse[rows]
        datasets = {"Z": res["Z"][inverse], "input_rows": rows, "eigenvalues": res["eigenvalues"],
                    "eigenvectors": res["eigenvectors"], "metric": res["metric"],
                    "metric_spectrum": res["metric_spectrum"],
                    "mds_residual": loc["mds_residual"][inverse],
                    "relative_position_error": res["relative_position_error"][inverse],
                    "distortion": res["check"]["per_point_distortion"][inverse]}
        landmark = {}
        if "landmark_rows" in g.datasets:
            rows, landmark = self._place_from_landmarks(res["Z"], datasets)
        attrs = {**landmark, "n_solves": res["n_solves"], "factorization": res["factorization"],
                 "metric_residual": res["metric_residual"],
                 "selection_ambiguity": res["ambiguity"], "modes": int(res["eigenvalues"].size),
                 "spectral_gap": res["spectral_gap"], "selected_modes": res["selected"],
                 "mean_mds_residual": float(loc["mds_residual"].mean()),
                 "mean_relative_position_error": float(res["relative_position_error"].mean()),
                 **pipeline.check_attrs(res["check"]),
                 "suggested_neighbors": self._suggested_neighbors() if res["check"]["failures"] else []}
        U = self.dataset().U
        if U is not None:
            U = np.asarray(U)[rows]
            datasets["truth"] = U
            attrs["affine_error"] = affine_error(datasets["Z"], U)
            attrs["rigid_error"] = rigid_error(datasets["Z"], U)
        if self.dataset().names:
            datasets["names"] = np.asarray(self.dataset().names, dtype="S")[rows]
        if self.cfg["data"].get("images"):
            attrs["image_folder"] = self.cfg["data"]["images"]  # for the thumbnails of `sake plot`
        return datasets, attrs


class Rollback:
    """Keep the artifacts a run replaces (as hard links) until it ends; put them back if it fails.

    A run that ends in a user error (exit 2) leaves the artifacts it had
    replaced as they were; new artifacts and a finished run are kept.
    """

    def __init__(self, paths):
        self.saved = {}
        for path in paths:
            if is_regular_file(path):
                backup = temp_path(path, ".old")
                with contextlib.suppress(OSError):
                    if os.path.lexists(backup):
                        os.remove(backup)
                    os.link(path, backup)
                    self.saved[path] = backup

    def restore(self):
        """Put every replaced artifact back."""
        for path, backup in self.saved.items():
            with contextlib.suppress(OSError):
                if not same_file(path, backup):
                    os.replace(backup, path)
        self.discard()

    def discard(self):
        for backup in self.saved.values():
            with contextlib.suppress(OSError):
                os.remove(backup)
        self.saved = {}


def _open_lock(path):
    """The lock file of a run folder, opened without following links or blocking on a pipe."""
    fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK, 0o644)
    if not is_regular_file(path):
        os.close(fd)
        raise OSError(f"'{path}' is not a regular file")
    return os.fdopen(fd, "a+")


@contextlib.contextmanager
def output_lock(output):
    """Exclusive lock on a run folder: a second `sake` on the same folder refuses."""
    lock = os.path.join(output, ".sake.lock")
    new_folder, new_lock = not os.path.isdir(output), not os.path.exists(lock)
    try:
        os.makedirs(output, exist_ok=True)
        fh = _open_lock(lock)
    except (OSError, ValueError) as exc:
        raise SakeError(f"cannot use the output folder '{output}': {getattr(exc, 'strerror', None) or exc}") from None
    try:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise SakeError(f"another sake process is working in '{output}'; wait for it to finish") from None
        # temporary files left by a killed run (we hold the lock, so nobody is writing them)
        remove_own_temps(output)
        yield
    except BaseException:
        _remove_created(output, lock if new_lock else None, new_folder)
        raise
    finally:
        fh.close()


def _remove_created(output, lock, folder):
    """After a failed run: remove the lock file and the output folder that it created, when left empty."""
    with contextlib.suppress(OSError):
        if lock is not None:
            os.remove(lock)
        if folder and not os.listdir(output):
            os.rmdir(output)


def run_stage(cfg, stage, reporter=None):
    """Run one stage (its inputs must be fresh). Returns (artifact, seconds)."""
    with output_lock(cfg["output"]):
        start = time.perf_counter()
        run = recall(cfg, reporter)
        run.preflight()
        announce_compilation(run.reporter)
        art = run.execute(stage)
        return art, time.perf_counter() - start


def run_all(cfg, force=False, reporter=None, on_stage=None):
    """Run every stage that is missing or stale (all with ``force``).

    ``on_stage(stage, action, seconds, reason)`` is called after each stage.
    When neither ``graph.k`` nor ``neighborhoods.K`` is set and the embedding
    fails its self-check, the next candidate pairs
    (:func:`sakecli.core.embed.neighbor_candidates`) are run in turn, as the
    estimator does, and the pair kept is remembered for this config in the
    run folder (:data:`NEIGHBORS_MEMORY`, with the data's fingerprint and the
    embedding's checksum), so that the next run is served from its artifacts
    (:func:`recall`); ``force`` forgets it.

    Returns
    -------
    list of (stage, 'ran' | 'skipped', seconds, reason) and the Run.
    """
    reporter = reporter or Reporter()
    auto = cfg["graph"]["k"] is None and cfg["neighborhoods"]["K"] is None
    with output_lock(cfg["output"]):
        run = Run(cfg, reporter) if force else recall(cfg, reporter)
        report, run = _run_stages(run.cfg, force, reporter, on_stage, run)
        if not auto or run.cfg is not cfg or not any(r[1] == "ran" for r in report):
            return report, run
        tried = [_outcome(run)]
        for k, K in run.load("solve").attrs.get("suggested_neighbors") or []:
            if not tried[-1][2]:
                break
            reporter.warn(f"self-check failed at (k, K) = {tried[-1][:2]}; trying ({k}, {K})")
            try:
                report, run = _run_stages(_with_neighbors(cfg, k, K), False, reporter, on_stage)
            except SakeError as exc:  # e.g. K beyond the points; the previous attempt's artifacts are back
                reporter.warn(f"({k}, {K}) cannot be tried: {exc}")
                continue
            tried.append(_outcome(run))
        best = min(tried, key=lambda t: (len(t[2]), t[3]))
        if best is not tried[-1]:
            report, run = _run_stages(_with_neighbors(cfg, *best[:2]), False, reporter, on_stage)
        _remember_neighbors(cfg, run, best[:2] if len(tried) > 1 else None)
    return report, run


#: file in the run folder naming the (k, K) pair that a failed self-check led to, for one config and data
NEIGHBORS_MEMORY = ".sake-neighbors.json"
#: the most bytes of NEIGHBORS_MEMORY that are read (sakecli writes about 300); a longer file is not sakecli's
NEIGHBORS_MEMORY_BYTES = 4096


def _memory_key(cfg):
    return config_hash({key: value for key, value in cfg.items() if key != "output"})


def _with_neighbors(cfg, k, K):
    """A copy of cfg with graph.k and neighborhoods.K set."""
    return {**cfg, "graph": {**cfg["graph"], "k": int(k)}, "neighborhoods": {**cfg["neighborhoods"], "K": int(K)}}


def _outcome(run):
    """(k, K, failures, distortion) of the run's embedding."""
    attrs = run.load("solve").attrs
    return int(run.load("graph").attrs["k"]), int(run.load("neighborhoods").attrs["K"]), \
        list(attrs.get("check_failures") or []), float(attrs.get("check_distortion", 0.0))


def _read_small_file(path, limit):
    """The bytes of a regular file of at most ``limit`` bytes, or None.

    Never opens a pipe, device, socket or folder (``O_NONBLOCK``, checked
    with ``fstat`` on the open descriptor), never follows a link, and reads
    at most ``limit + 1`` bytes whatever the file's size.
    """
    import stat

    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except OSError:
        return None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode) or info.st_size > limit:
            return None
        data = os.read(fd, limit + 1)
        return data if len(data) <= limit else None
    except OSError:
        return None
    finally:
        os.close(fd)


def _memory_digest(memory):
    """Digest over every field of a NEIGHBORS_MEMORY record but the digest itself."""
    from .digest import json_digest

    return json_digest("sakecli-neighbors", {key: value for key, value in memory.items() if key != "digest"})


def _read_memory(path):
    """The record in NEIGHBORS_MEMORY when it is intact (sakecli's marker and a matching digest), else None."""
    import json

    from .artifacts import MAGIC

    raw = _read_small_file(path, NEIGHBORS_MEMORY_BYTES)
    try:
        memory = json.loads(raw.decode()) if raw is not None else None
    except (ValueError, UnicodeDecodeError):
        return None
    if not isinstance(memory, dict) or memory.get("_magic") != MAGIC or memory.get("digest") != _memory_digest(memory):
        return None
    pair = (memory.get("k"), memory.get("K"))
    if not all(type(v) is int and 1 <= v < 2 ** 31 for v in pair):  # noqa: E721 (bool is not a count)
        return None
    return memory


def recall(cfg, reporter=None):
    """A :class:`Run` of cfg, with the (k, K) pair an earlier run chose after a failed self-check when there is one.

    The remembered pair is used only when it is provably what sakecli chose
    for this config and this data: the record in :data:`NEIGHBORS_MEMORY` is
    intact (its digest), names this config and the data's current
    fingerprint, and the embedding it names is in the folder and fresh for
    that pair.  Anything else (a changed data file, an edited, foreign,
    oversized or special file, a pair out of range) is ignored: the run
    searches again, as a first run does.
    """
    run = Run(cfg, reporter)
    if cfg["graph"]["k"] is not None or cfg["neighborhoods"]["K"] is not None:
        return run
    memory = _read_memory(os.path.join(cfg["output"], NEIGHBORS_MEMORY))
    if memory is None or memory.get("config") != _memory_key(cfg):
        return run
    try:
        if memory.get("data") != run.fingerprint():
            return run
        chosen = Run(_with_neighbors(cfg, memory["k"], memory["K"]), reporter)
        chosen._fingerprint = run.fingerprint()
        if chosen.status("solve")[0] != "fresh" or chosen.load("solve").checksum != memory.get("embedding"):
            return run
    except (SakeError, OSError, KeyError, ValueError, TypeError):
        return run
    chosen.reporter.log(f"  (k, K) = ({memory['k']}, {memory['K']}), kept by an earlier run after the defaults "
                        f"failed the self-check ({NEIGHBORS_MEMORY}; --force chooses again)")
    return chosen


def _owned_memory(path):
    """True when NEIGHBORS_MEMORY may be written over: absent, or a regular file carrying sakecli's marker."""
    from .artifacts import MAGIC

    if not os.path.lexists(path):
        return True
    raw = _read_small_file(path, NEIGHBORS_MEMORY_BYTES)
    return raw is not None and MAGIC.encode() in raw


def _remember_neighbors(cfg, run, pair):
    """Record the pair chosen for cfg and its data in NEIGHBORS_MEMORY atomically (``pair`` None: forget it).

    ``run`` holds the chosen embedding, whose checksum the record names.  A
    file of that name that sakecli did not write is left alone.
    """
    import json

    from .artifacts import MAGIC

    path = os.path.join(cfg["output"], NEIGHBORS_MEMORY)
    if not _owned_memory(path):
        return
    if pair is None:
        with contextlib.suppress(FileNotFoundError):
            os.remove(path)
        return
    memory = {"_magic": MAGIC, "config": _memory_key(cfg), "data": run.fingerprint(), "k": int(pair[0]),
              "K": int(pair[1]), "embedding": run.load("solve").checksum}
    memory["digest"] = _memory_digest(memory)
    tmp = temp_path(path)
    with open(tmp, "w") as fh:
        json.dump(memory, fh)
    os.replace(tmp, path)


def _run_stages(cfg, force, reporter, on_stage, run=None):
    """The stage loop of :func:`run_all` (the caller holds the output lock); ``run``: a Run of cfg to continue."""
    run = Run(cfg, reporter) if run is None else run
    report = []
    if force or any(run.status(stage)[0] != "fresh" for stage in STAGES):
        run.preflight()  # before any line is printed or any file written
        announce_compilation(reporter)
    rollback = Rollback([run.path(stage) for stage in STAGES])
    try:
        for stage in STAGES:
            start = time.perf_counter()
            state, reason = run.status(stage)
            if state == "fresh" and not force:
                report.append((stage, "skipped", time.perf_counter() - start, reason))
            else:
                run.execute(stage)
                report.append((stage, "ran", time.perf_counter() - start, "forced" if force else reason))
            if on_stage is not None:
                on_stage(*report[-1])
    except SakeError:
        rollback.restore()
        raise
    finally:
        rollback.discard()
    return report, run
