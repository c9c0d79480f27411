"""The artifact store: a stage's hash, freshness, checkpoints, the run cache's reuse, and the rollback of a failed run.

A stage is fresh when its artifact exists, verifies against its checksum, was written by this package version,
its recorded inputs (data fingerprint, input artifacts' checksums) equal the current ones, and it carries the
stage's current hash (:meth:`ArtifactStore.config_hash`: the resolved values of the keys it declares in
:data:`sakecli.core.steps.STEPS`, its code fingerprint, its inputs' checksums and hashes)."""

import contextlib
import functools
import importlib.util
import os
import time

import numpy as np

from .._version import __version__
from ..core.graph import merge_duplicates
from ..core.landmarks import landmark_count
from ..core.steps import STEP, STEP_NAMES, Step
from ..errors import ArtifactError, DataError, SakeError
from ..io.digest import file_digest
from ..io.hdf5 import (
    Artifact,
    ArtifactWriter,
    read_artifact,
    read_artifact_lazily,
    read_provenance,
    read_result,
    typed_result,
    write_artifact,
)
from ..io.loaders import data_fingerprint, load_data
from ..io.safety import (
    check_target,
    is_regular_file,
    link_temp,
    same_file,
)
from ..io.schema import SCHEMAS
from ..io.sources import is_source
from ..io.zarr_rows import row_store_in
from ..params import check_settings
from .cache import FOLDER as RUN_CACHE_FOLDER
from .cache import RunCache
from .config import config_hash, config_values, embed_options
from .engine import check_scheduler, is_distributed, make_engine, require_dask
from .report import Reporter


def config_value(cfg, key):
    """The value of a dotted config key, e.g. ``config_value(cfg, "graph.k")``."""
    node = cfg
    for part in key.split("."):
        node = node[part]
    return node


@functools.cache
def module_digest(name):
    """blake2b of a module's source file, read once per process (without importing it)."""
    spec = importlib.util.find_spec(name)
    if spec is None or not spec.origin or not os.path.isfile(spec.origin):
        raise KeyError(f"no source for module {name}")
    return file_digest(spec.origin)


def code_fingerprint(stage):
    """Hash of the source of the modules a stage runs: editing any of them makes the stage stale.

    ``stage`` is a name in :data:`STEPS` or a :class:`sakecli.core.steps.Step`.
    """
    modules = stage.code if isinstance(stage, Step) else STEP[stage].code
    return config_hash(*[(name, module_digest(name)) for name in modules])


class Stale(SakeError):
    """A step that is not fresh, met by a store that may not compute (:meth:`ArtifactStore.status`)."""

    def __init__(self, stage, state, reason):
        super().__init__(f"{stage} is {state} ({reason})")
        self.stage, self.state, self.reason = stage, state, reason


class LazyEngine:
    """The config's engine (:func:`sakecli.run.engine.make_engine`), started on first use and closed by :meth:`close`.

    A run whose chunked steps are all fresh never starts a Dask cluster.
    """

    def __init__(self, ecfg):
        self.ecfg = ecfg
        self.distributed = is_distributed(ecfg["kind"], ecfg["scheduler"])
        self._engine = None

    @property
    def where(self):
        """Where the chunks run, in words."""
        if not self.distributed:
            return "this process"
        if self.ecfg["scheduler"]:
            return f"the Dask scheduler {self.ecfg['scheduler']}"
        return f"a local Dask cluster of {self.ecfg['workers']} workers"

    @property
    def writes_rows(self):
        """Whether the placement's tasks write their rows themselves (:attr:`sakecli.run.engine.DaskEngine.writes_rows`)."""
        return self.distributed

    def map_chunks(self, *args, **kwargs):
        if self._engine is None:
            ecfg = self.ecfg
            self._engine = make_engine(ecfg["kind"], ecfg["workers"], ecfg["scheduler"])
        return self._engine.map_chunks(*args, **kwargs)

    def close(self):
        if self._engine is not None:
            self._engine.close()
            self._engine = None


class CheckpointStore:
    """Checkpoints of a declared list of steps in one output folder (the DVC model: a step is params + deps + outs).

    ``step(name, params, inputs, compute)`` returns the step's artifact:
    read when it is fresh (the module docstring), restored from the run cache
    when an earlier run wrote it for these settings (:mod:`sakecli.run.cache`),
    else computed and written.  It decides nothing else: the embedding's
    chain is :mod:`sakecli.core.embed`'s (:class:`ArtifactStore`), the
    deformation's :class:`sakecli.run.deform.DeformRun`'s.

    Attributes
    ----------
    cfg : the validated config
    reporter : :class:`Reporter`
    table : {name: :class:`sakecli.core.steps.Step`}, the steps; an input that is not a step is the data (its :meth:`fingerprint`)
    force : set of stage names computed even when fresh
    target : str or None; set, only that stage is computed and the stages before it must be fresh
    computed : bool, whether this store computed or restored a step (rather than finding it fresh)
    verify : bool, rehash every artifact read, even one unchanged since it was last verified
    use_cache : bool, restore from and add to the run cache
    report : {stage: (stage, 'ran' | 'restored' | 'skipped', seconds, reason)} of the latest time each step was met
    """

    def __init__(self, cfg, table, reporter=None):
        self.cfg = cfg
        self.table = table
        self.output = cfg["output"]
        self.reporter = reporter or Reporter()
        self.force = set()
        self.target = None  # `sake <stage>`: the one stage computed; the stages before it must be fresh
        self.computed = False
        self.report = {}
        self.on_stage = None
        self._check_only = False
        self._fingerprint = None
        self._results = {}  # stage -> the typed result (:mod:`sakecli.core.steps.results`) the chain got last
        self._hashes = {}  # stage -> the hash of that artifact
        self._verified = {}  # (path, checksum) -> Artifact read and verified in this process
        self.cache = RunCache(self.output)
        self.use_cache = True
        self.verify = False  # `sake run --verify`: rehash every artifact, changed or not

    def fingerprint(self):
        """The content fingerprint of the data the first step reads."""
        raise NotImplementedError

    def path(self, stage):
        return os.path.join(self.output, SCHEMAS[self.table[stage].schema].file)

    def load(self, stage):
        """The verified result of a stage: the one the chain got last, else the file's as it is.

        Its typed result (:data:`sakecli.core.steps.results.RESULTS`), over the artifact file.
        """
        if stage in self._results:
            return self._results[stage]
        return typed_result(read_artifact(self.path(stage), self.table[stage].schema))

    def config_hash(self, stage):
        """The hash of ``stage``'s artifact as the chain met it last (after :meth:`status` or a run)."""
        return self._hashes[stage]

    def step(self, name, params, inputs, compute, streamed=False):
        """The artifact of step ``name``: fresh from disk, or computed and written (see the class docstring)."""
        start = time.perf_counter()
        h, current = self.step_hash(name, params, inputs)
        state, reason = self._state(name, h, current)
        if state == "fresh" and name not in self.force:
            art, action = self._read(self.path(name), self.table[name].schema), "skipped"
        elif self._check_only:
            raise Stale(name, state, reason)
        elif self.target is not None and self._before(name, self.target):
            raise ArtifactError(
                f"stage '{self.target}' needs a fresh {SCHEMAS[self.table[name].schema].file}, which is {state} "
                f"({reason}); run `sake {name} CONFIG` first, or `sake run CONFIG`"
            )
        elif self.cached(name) and name not in self.force and self._restored(name, h, current):
            art, action = self._read(self.path(name), self.table[name].schema), "restored"
            reason = f"{reason}; an earlier run's artifact for these settings ({RUN_CACHE_FOLDER})"
            self.computed = True  # what the folder held changed: not simply the answer an earlier run kept
        else:
            art, action = self._write(name, h, current, compute, streamed), "ran"
            reason = "forced" if name in self.force else reason
            self.computed = True
        self._results[name], self._hashes[name] = typed_result(art), h
        self.report[name] = (name, action, time.perf_counter() - start, reason)
        if self.on_stage is not None and not self._check_only:
            self.on_stage(*self.report[name])
        return self._results[name]

    def cached(self, name):
        """Whether step ``name`` is restored from and kept in the run cache (:attr:`use_cache`)."""
        return self.use_cache

    def step_hash(self, name, params, inputs):
        """(the hash a fresh artifact of ``name`` carries, {input: its data fingerprint or checksum}).

        It covers the resolved values of the config keys the stage declares in
        :data:`STEPS` (``params`` as the chain resolved them; a declared
        key the chain does not resolve, such as the data section's, as the
        config gives it), the fingerprint of the stage's code, and for each
        input the data fingerprint, or the input artifact's checksum and hash;
        so a change upstream reaches every later stage.
        """
        declared = self.table[name].params
        undeclared = set(params) - set(declared)
        if undeclared:
            raise KeyError(f"stage {name} does not declare {sorted(undeclared)} in STEPS")
        values = {key: params[key] if key in params else config_value(self.cfg, key) for key in declared}
        names = self.table[name].inputs
        current = {i: inputs[i].checksum if i in self.table else self.fingerprint() for i in names}
        ids = {i: (current[i], self._hashes[i]) if i in self.table else current[i] for i in names}
        return config_hash(name, values, code_fingerprint(self.table[name]), ids), current

    def _state(self, stage, h, current):
        """(state, reason) of the artifact of ``stage`` against the hash and inputs it must carry."""
        path = self.path(stage)
        if os.path.lexists(path) and not is_regular_file(path):
            raise ArtifactError(
                f"'{path}' is a link or another special file, not an artifact; sakecli reads and "
                f"writes only regular files in its run folder: remove it (its stage then runs "
                f"again)"
            )
        if not os.path.exists(path):
            return "missing", f"{os.path.basename(path)} does not exist"
        try:
            prov = read_provenance(path)
        except ArtifactError as exc:
            return "corrupt", str(exc)
        if prov["stage"] != self.table[stage].schema:
            return "corrupt", f"{path} was written by stage '{prov['stage']}'"
        if prov["version"] != __version__:
            return "stale", f"written by sakecli {prov['version']}"
        for name in self.table[stage].inputs:
            if prov["inputs"].get(name) != current[name]:
                return "stale", f"its input {name} changed" if name in self.table else "the data changed"
        if prov["config_hash"] != h:
            return "stale", "its config or code changed"
        try:
            self._read(path, self.table[stage].schema)
        except ArtifactError as exc:
            return "corrupt", str(exc)
        return "fresh", "up to date"

    def _before(self, a, b):
        """True when step ``a`` comes before step ``b`` in the table."""
        names = list(self.table)
        return names.index(a) < names.index(b)

    def _restored(self, stage, h, current):
        """True when the run cache held the artifact of (stage, hash) and it is in place, fresh, now."""
        if not self.cache.restore(stage, h, self.path(stage)):
            return False
        return self._state(stage, h, current)[0] == "fresh"

    def _read(self, path, stage):
        """The verified artifact at ``path``.

        Verified once per process; and not again while the file is unchanged
        since an earlier verification (:mod:`sakecli.run.cache`) unless
        :attr:`verify` is set; its datasets are then read when first used.
        """
        checksum = read_provenance(path)["checksum"]
        key = (os.path.abspath(path), checksum)
        if key not in self._verified:
            if not self.verify and self.cache.verified(path) == checksum:
                self._verified[key] = read_artifact_lazily(path, stage)
            else:
                self._verified[key] = read_artifact(path, stage)
                self.cache.record_verified(path, checksum)
        return self._verified[key]

    def _write(self, stage, h, inputs, compute, streamed):
        """Compute a step and write its artifact; the artifact as written."""
        path = self.path(stage)
        if streamed:
            # written chunk by chunk as it is computed (its checksum over the blocks as they were written);
            # its datasets are read back when a later step asks for them, so none is held here whole
            with ArtifactWriter(path, self.table[stage].schema) as writer:
                attrs = compute(writer)
                writer.commit(attrs, h, inputs)
            art = read_artifact_lazily(path, self.table[stage].schema)
        else:
            datasets, attrs = compute()
            digest = write_artifact(path, self.table[stage].schema, datasets, attrs, h, inputs)
            prov = {"stage": stage, "version": __version__, "config_hash": h, "inputs": inputs, "checksum": digest}
            art = Artifact(path, self.table[stage].schema, datasets, attrs, prov)
        self._verified[(os.path.abspath(path), art.checksum)] = art
        if self.cached(stage):
            self.cache.keep(stage, h, path)
        self.cache.record_verified(path, art.checksum)
        return art


class ArtifactStore(CheckpointStore):
    """The store of the command line: each step of :func:`sakecli.core.embed.embed_points` checkpointed to an artifact.

    The chain itself, and every decision in it, is :mod:`sakecli.core.embed`'s;
    this class only reads, checks and writes artifacts (:class:`CheckpointStore`),
    loads the data and checks it before anything is written.
    """

    def __init__(self, cfg, reporter=None):
        super().__init__(cfg, STEP, reporter)
        self._dataset = None
        self.landmark_memo = {}  # count -> the landmark rows of this config's data (selected once per store)

    # -- inputs ----------------------------------------------------------
    def fingerprint(self):
        if self._fingerprint is None:
            self._fingerprint = data_fingerprint(self.cfg["data"])
        return self._fingerprint

    def dataset(self):
        if self._dataset is None:
            ds = load_data(self.cfg["data"], lazy=None)  # a large point file stays in it (sakecli/io/sources.py)
            if is_source(ds.X) and landmark_count(self.options(), ds.X.shape[0]) is None:
                ds.X = np.asarray(ds.X)  # the full solve holds every point
            self._dataset = ds
            self._fingerprint = self._dataset.fingerprint
        return self._dataset

    def options(self):
        """The :class:`sakecli.params.EmbedOptions` of the config."""
        return embed_options(self.cfg)

    def row_store(self):
        """Where a distributed engine's workers write the placed rows: a Zarr folder in the output folder."""
        return row_store_in(self.output)

    # -- the chain -------------------------------------------------------
    def embed(self, stop_after=None, retry=True, engine=None):
        """:func:`sakecli.core.embed.embed_points` of the config's data through this store."""
        from ..core.embed import embed_points

        ds = self.dataset()
        images = self.cfg["data"].get("images")
        return embed_points(
            ds.X,
            self.options(),
            store=self,
            engine=engine,
            report=self.reporter,
            truth=ds.U,
            names=ds.names or None,
            solve_attrs={"image_folder": images} if images else None,
            stop_after=stop_after,
            retry=retry,
        )

    def status(self, stage):
        """(state, reason) of ``stage`` with state in 'fresh', 'missing', 'stale', 'corrupt'; nothing is computed."""
        self._check_only = True
        try:
            self.embed(stop_after=stage, retry=False)
        except Stale as exc:
            return exc.state, exc.reason
        finally:
            self._check_only = False
        return "fresh", "up to date"

    def warm_start(self, n):
        """Start vector from the previous embedding.h5 (None when there is none of n points)."""
        if not os.path.exists(self.path("solve")):
            return None
        try:
            old = read_result(self.path("solve"), "solve").eigenvectors
        except ArtifactError:
            return None
        return old.sum(axis=1) if old.shape[0] == n else None

    # -- before anything is written ------------------------------------------
    def preflight(self):
        """Check the data against the config before anything is written (clear errors, exit 2)."""
        from ..core.landmarks import landmark_rows

        if is_distributed(self.cfg["engine"]["kind"], self.cfg["engine"]["scheduler"]):
            require_dask()  # before the data are read: a missing extra is said first
        X = self.dataset().X
        self.check_truth_width()
        if self.check_distance_graph(X):
            check_settings(config_values(self.cfg), n=X.shape[0])
            self.check_targets()
            return
        rows = landmark_rows(X, self.options(), self.landmark_memo)
        if rows is not None and self.cfg["graph"]["components"] == "largest":
            raise DataError(
                "solve.landmarks places every point, and graph.components: largest leaves some "
                "without a coordinate; set graph.components to each or refuse, or solve.landmarks "
                "to none"
            )
        distinct = merge_duplicates(X if rows is None else X[rows])[0].size
        # the rules between the parameters and the data, shared with the estimator (sakecli/params.py)
        check_settings(config_values(self.cfg), n=distinct, D=X.shape[1])
        if self.cfg["engine"]["scheduler"]:
            check_scheduler(self.cfg["engine"]["scheduler"])  # a Dask scheduler answers, or exit 2 now
        self.check_targets()

    def check_distance_graph(self, X):
        """True when the data are a distance graph (``graph.metric: precomputed``); refuse data that are
        not one under that metric, and a sparse matrix under the other."""
        import scipy.sparse as sp

        data, precomputed = self.cfg["data"], self.cfg["graph"]["metric"] == "precomputed"
        if sp.issparse(X) and not precomputed:
            raise DataError(
                f"'{data.get('path')}' is a sparse matrix: a distance graph, not points; set graph.metric: "
                f"precomputed to embed it"
            )
        if not precomputed:
            return False
        if data.get("generator") or data.get("images"):
            raise DataError(
                "graph.metric: precomputed embeds a distance graph from data.path (a sparse .npz written by "
                "scipy.sparse.save_npz, or a square .npy, .h5 or .mat of every pairwise distance), not the "
                f"points of {'data.generator' if data.get('generator') else 'data.images'}; set graph.metric: "
                f"euclidean, or give the distances in data.path"
            )
        if X.shape[0] != X.shape[1]:
            raise DataError(
                f"graph.metric: precomputed needs an n x n matrix of distances; '{data.get('path')}' holds "
                f"{X.shape[0]} x {X.shape[1]}: set graph.metric: euclidean to embed its rows as points"
            )
        return True

    def check_truth_width(self):
        """Refuse a ground truth the config names (``data.truth``) whose columns are not ``dim``: its
        affine_error would compare the embedding with coordinates of another dimension."""
        U, named, dim = self.dataset().U, self.cfg["data"].get("truth"), self.cfg["dim"]
        if U is None or not named or U.shape[1] == dim:
            return
        raise DataError(
            f"the ground truth '{named}' (data.truth) of '{self.cfg['data'].get('path')}' has "
            f"{U.shape[1]} columns, but dim = {dim}: the errors against it would compare coordinates "
            f"of different dimensions; name the dataset of the {dim}-D coordinates in data.truth, set "
            f"dim to {U.shape[1]}, or remove data.truth"
        )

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
        for stage in STEP_NAMES:
            path = self.path(stage)
            for other, what in inputs.items():
                if same_file(path, other):
                    raise DataError(
                        f"{what} '{other}' is the output folder's {SCHEMAS[stage].file}, which "
                        f"the {stage} stage writes; move the data or choose another output folder"
                    )
            check_target(path)


class Rollback:
    """Keep the artifacts a run replaces (as hard links) until it ends; put them back if it fails.

    A run that ends in a user error (exit 2) leaves the artifacts it had
    replaced as they were; new artifacts and a finished run are kept.
    """

    def __init__(self, paths):
        self.saved = {}
        for path in paths:
            if is_regular_file(path):
                with contextlib.suppress(OSError):
                    self.saved[path] = link_temp(path, path, ".old")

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
