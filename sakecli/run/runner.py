"""The runner: one stage or the whole chain of a config, under the run folder's lock, with its (k, K) memory."""

import contextlib
import fcntl
import os
import time

from ..core.steps import STEP_NAMES
from ..errors import SakeError
from ..io.safety import (
    is_regular_file,
    remove_own_temps,
)
from ..io.zarr_rows import remove_stale_row_store
from .cache import FOLDER as RUN_CACHE_FOLDER
from .cache import NEIGHBORS, RunCache
from .config import config_hash
from .report import announce_compilation
from .store import (
    ArtifactStore,
    LazyEngine,
    Rollback,
)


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
        remove_stale_row_store(output)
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
    """Run one stage: the chain up to ``stage``, whose earlier stages must be fresh (else the error names them).

    No (k, K) retry (that is `sake run`'s).  Returns (its result, seconds).
    """
    with output_lock(cfg["output"]):
        start = time.perf_counter()
        store = recall(cfg, reporter)
        store.force, store.target = {stage}, stage
        _execute(store, stop_after=stage, retry=False)
        return store.load(stage), time.perf_counter() - start


def run_all(cfg, force=False, reporter=None, on_stage=None, verify=False):
    """Run every stage that is missing or stale (all with ``force``).

    A stage whose artifact for these settings an earlier run left in the run
    cache is restored from it instead (:mod:`sakecli.run.cache`); ``verify``
    rehashes every artifact read, changed since its last verification or not.

    ``on_stage(stage, action, seconds, reason)`` is called after each stage.
    When neither ``graph.k`` nor ``neighborhoods.K`` is set and the embedding
    fails its self-check, the chain tries the next candidate pairs
    (:func:`sakecli.core.embed.neighbor_candidates`) as the estimator's does,
    and the pair kept is remembered for this config in the run folder
    (:data:`NEIGHBORS_MEMORY`, with the data's fingerprint and the
    embedding's checksum), so that the next run is served from its artifacts
    (:func:`recall`); ``force`` forgets it.

    Returns
    -------
    list of (stage, 'ran' | 'restored' | 'skipped', seconds, reason), the latest of each stage, and the
    :class:`ArtifactStore`.
    """
    auto = cfg["graph"]["k"] is None and cfg["neighborhoods"]["K"] is None
    with output_lock(cfg["output"]):
        store = ArtifactStore(cfg, reporter) if force else recall(cfg, reporter, verify)
        store.force = set(STEP_NAMES) if force else set()
        store.on_stage, store.verify = on_stage, verify
        emb = _execute(store)
        if auto and store.cfg is cfg and store.computed:
            first = emb.tried[0][:2]
            _remember_neighbors(cfg, store, (emb.k, emb.K) if (emb.k, emb.K) != tuple(first) else None)
    return [store.report[stage] for stage in STEP_NAMES if stage in store.report], store


def _execute(store, stop_after=None, retry=True):
    """The chain through ``store`` (the caller holds the output lock), with the preflight and the rollback.

    The preflight runs before any line is printed or any file written, unless
    every stage is fresh; on an error every artifact the run replaced is put back.
    """
    if store.force or store.status(stop_after or STEP_NAMES[-1])[0] != "fresh":
        store.preflight()
        announce_compilation(store.reporter)
    engine = LazyEngine(store.cfg["engine"])
    try:
        with rolled_back_on_error([store.path(stage) for stage in STEP_NAMES]):
            return store.embed(stop_after=stop_after, retry=retry, engine=engine)
    finally:
        engine.close()


@contextlib.contextmanager
def rolled_back_on_error(paths):
    """Put back every file of ``paths`` that the block replaced or created, when it ends in a SakeError.

    Every pipeline's runs go through it (the embedding's :func:`_execute`, `sake deform`'s
    :func:`sakecli.run.deform.run_deform`): a failed run leaves the folder as it found it.
    """
    rollback = Rollback(paths)
    try:
        yield
    except SakeError:
        rollback.restore()
        raise
    finally:
        rollback.discard()


def _memory_key(cfg):
    """The key of the (k, K) record: the config's hash without its output folder."""
    return config_hash({key: value for key, value in cfg.items() if key != "output"})


def _with_neighbors(cfg, k, K):
    """A copy of cfg with graph.k and neighborhoods.K set."""
    return {**cfg, "graph": {**cfg["graph"], "k": int(k)}, "neighborhoods": {**cfg["neighborhoods"], "K": int(K)}}


def _memory_digest(memory):
    """Digest over every field of a (k, K) record but the digest itself and the marker."""
    from ..io.digest import json_digest

    return json_digest(
        "sakecli-neighbors", {key: value for key, value in memory.items() if key not in ("digest", "_magic")}
    )


def _read_memory(cache):
    """The run cache's (k, K) record when it is intact (the cache's marker and a matching digest), else None."""
    memory = cache.neighbors()
    if memory is None or memory.get("digest") != _memory_digest(memory):
        return None
    pair = (memory.get("k"), memory.get("K"))
    if not all(type(v) is int and 1 <= v < 2**31 for v in pair):  # noqa: E721 (bool is not a count)
        return None
    return memory


def recall(cfg, reporter=None, verify=False):
    """An :class:`ArtifactStore` of cfg, with the (k, K) pair an earlier run chose after a failed self-check when there is one.

    The remembered pair is used only when it is provably what sakecli chose
    for this config and this data: the run cache's record (:meth:`RunCache.neighbors`) is
    intact (its digest), names this config and the data's current
    fingerprint, and the embedding it names is in the folder and fresh for
    that pair (rehashed with ``verify``, as `sake run --verify` does).  Anything else (a changed data file, an edited, foreign,
    oversized or special file, a pair out of range) is ignored: the run
    searches again, as a first run does.
    """
    run = ArtifactStore(cfg, reporter)
    if cfg["graph"]["k"] is not None or cfg["neighborhoods"]["K"] is not None:
        return run
    memory = _read_memory(RunCache(cfg["output"]))
    if memory is None or memory.get("config") != _memory_key(cfg):
        return run
    try:
        if memory.get("data") != run.fingerprint():
            return run
        chosen = ArtifactStore(_with_neighbors(cfg, memory["k"], memory["K"]), reporter)
        chosen._fingerprint = run.fingerprint()
        chosen.verify = verify  # `sake run --verify` rehashes the remembered pair's artifacts too
        if chosen.status("solve")[0] != "fresh" or chosen.load("solve").checksum != memory.get("embedding"):
            return run
    except (SakeError, OSError, KeyError, ValueError, TypeError):
        return run
    chosen.reporter.log(
        f"  (k, K) = ({memory['k']}, {memory['K']}), kept by an earlier run after the defaults "
        f"failed the self-check (the run cache's {RUN_CACHE_FOLDER}/{NEIGHBORS}; --force chooses again)"
    )
    return chosen


def _remember_neighbors(cfg, run, pair):
    """Record the pair chosen for cfg and its data in the run cache (``pair`` None: forget it).

    ``run`` holds the chosen embedding, whose checksum the record names.
    """
    cache = RunCache(cfg["output"])
    if pair is None:
        cache.forget_neighbors()
        return
    memory = {
        "config": _memory_key(cfg),
        "data": run.fingerprint(),
        "k": int(pair[0]),
        "K": int(pair[1]),
        "embedding": run.load("solve").checksum,
    }
    memory["digest"] = _memory_digest(memory)
    cache.remember_neighbors(memory)
