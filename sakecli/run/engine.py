"""Where the per-chunk work runs: in this process, or as tasks on a Dask cluster (``dask.distributed``).

An engine maps a function over row chunks of an array: ``fn(X[start:stop],
shared)`` for each chunk, each result handed to ``sink(i, result)`` in
whatever order the chunks finish.  Given a ``source`` (a picklable row
source such as :class:`sakecli.io.sources.RowSource`, which pickles as the
file's path and format), a Dask task reads its own rows from the file; the
client then sends no rows at all, and ``shared`` is sent once per map.  The
chunks and the arithmetic are the same whichever engine runs them, so the results are the same bits (the function
must depend on its chunk and ``shared`` only, as
:func:`sakecli.core.landmarks.place_chunk` does).

Config keys (result-neutral): ``engine.kind`` ('local' or 'dask'),
``engine.workers`` (processes of the loopback ``LocalCluster`` that
``kind: dask`` starts) and ``engine.scheduler`` (address of a running
scheduler, e.g. ``tcp://host:8786``, used instead of starting one).
"""

import contextlib
import os
import re
from concurrent.futures import CancelledError

import numpy as np

from ..core.chunks import LocalEngine, call_chunk, in_order  # noqa: F401 (the in-process engine)
from ..errors import SakeError

#: seconds to wait for a scheduler (the connection and its first answer) before the run is refused
CONNECT_TIMEOUT = 10
#: address schemes a scheduler may be reached by (``host:port`` alone means tcp)
SCHEMES = ("tcp", "tls")
_HOST = re.compile(r"^(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9]([A-Za-z0-9.-]*[A-Za-z0-9])?)$")
#: chunks in flight per worker (bounds the memory the client holds for submitted chunks)
IN_FLIGHT_PER_WORKER = 2
#: times a chunk whose result was lost with its worker is submitted again (a task that fails is not)
LOST_RESUBMITS = 3


#: engine.workers' default; a machine with fewer cores may still start that many
DEFAULT_WORKERS = 2


def max_workers():
    """The most worker processes a local cluster may start: the CPU cores this process may use (at least
    :data:`DEFAULT_WORKERS`)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover (not Linux)
        cores = os.cpu_count() or 1
    return max(DEFAULT_WORKERS, cores)


def workers_error(workers):
    """Why ``engine.workers`` cannot be started here (more processes than cores), or None."""
    limit = max_workers()
    if workers > limit:
        return (
            f"config key 'engine.workers' = {workers} is more than the {limit} worker processes this machine "
            f"can run (one per CPU core); each is a process of a few hundred MB: set at most {limit}"
        )
    return None


def scheduler_error(address):
    """Why ``engine.scheduler`` is not a scheduler address (``tcp://host:port``, ``tls://...``, ``host:port``), or
    None when it is one (or None: no scheduler)."""
    if address is None:
        return None
    wanted = "give tcp://HOST:PORT (e.g. tcp://127.0.0.1:8786), or leave it out to start a local cluster"
    scheme, sep, rest = address.rpartition("://")
    if not sep:
        scheme = "tcp"
    key = "config key 'engine.scheduler' (--scheduler)"
    if scheme not in SCHEMES:
        return f"{key} has the scheme '{scheme[:20]}', not one of {', '.join(SCHEMES)}; {wanted}"
    host, colon, port = rest.rpartition(":")
    if not colon or not _HOST.match(host) or not port.isdigit() or not 1 <= int(port) <= 65535:
        shown = address if len(address) <= 60 else address[:57] + "..."
        return f"{key} = '{shown}' is not an address of the form HOST:PORT (port 1-65535); {wanted}"
    return None


def _identify(address, timeout):
    """The scheduler's ``identity`` answer, asked on a connection of its own with every step bounded by
    ``timeout`` seconds (distributed's own connect does not bound the handshake)."""
    import asyncio
    import concurrent.futures

    from distributed.core import rpc

    async def ask():
        async with rpc(address, timeout=timeout) as scheduler:
            return await asyncio.wait_for(scheduler.identity(), timeout)

    pool = concurrent.futures.ThreadPoolExecutor(1)  # its own event loop, whatever the caller runs
    try:
        return pool.submit(lambda: asyncio.run(asyncio.wait_for(ask(), timeout))).result(timeout + 5)
    finally:
        pool.shutdown(wait=False)  # an interrupt does not wait for the bounded request


def check_scheduler(address, timeout=None):
    """Raise a :class:`SakeError` unless a Dask scheduler answers at ``address`` within ``timeout`` seconds."""
    import concurrent.futures

    timeout = CONNECT_TIMEOUT if timeout is None else timeout
    fix = "check the address and that the scheduler is running, or set engine.kind: local"
    try:
        answer = _identify(address, timeout)
    except (OSError, concurrent.futures.TimeoutError) as exc:  # TimeoutError is an OSError
        reason = str(exc) or f"no answer in {timeout} s"
        raise SakeError(f"cannot reach the Dask scheduler at '{address}' ({reason}); {fix}") from None
    except (Exception, MemoryError) as exc:  # bytes that are not Dask's protocol (any decoding error)
        raise SakeError(f"'{address}' did not answer as a Dask scheduler ({type(exc).__name__}); {fix}") from None
    if not isinstance(answer, dict) or answer.get("type") != "Scheduler":
        raise SakeError(f"'{address}' answered, but not as a Dask scheduler; {fix}")


def _run_chunk(fn, chunk, shared, start, stop, rows):
    """A chunk on a worker, with one numba thread (the worker is one of several processes on the machine)."""
    import numba

    numba.set_num_threads(1)
    return call_chunk(fn, chunk, shared, start, stop, rows)


def _shared(value):
    """The object every chunk of a map shares (a task, so that Dask can run it again where it was lost)."""
    return value


def _run_source_chunk(fn, source, shared, start, stop, rows):
    """A chunk on a worker that reads its rows start:stop from ``source`` itself (opened once per process)."""
    return _run_chunk(fn, np.asarray(source[start:stop]), shared, start, stop, rows)


@contextlib.contextmanager
def _main_script_hidden():
    """Start worker processes without re-running the main script.

    Workers are spawned processes, and a spawned process first runs the
    parent's main script by its path; a launcher without an
    ``if __name__ == "__main__"`` guard (some installers write ``sake`` so)
    would start the whole command again in every worker.  The tasks only need
    sakecli's modules, which the workers import by name.
    """
    import sys

    main = sys.modules.get("__main__")
    path = getattr(main, "__file__", None)
    hide = path is not None and getattr(main, "__spec__", None) is None
    if hide:
        del main.__file__
    try:
        yield
    finally:
        if hide:
            main.__file__ = path


class DaskEngine:
    """The chunks as tasks on a Dask cluster: a loopback ``LocalCluster`` of ``workers`` processes, or the
    running scheduler at ``scheduler``.

    A worker that dies mid-run has its tasks run again on the others (Dask's
    retries); when a task cannot be finished a :class:`~sakecli.errors.SakeError`
    says so.
    """

    #: the placement's tasks write their rows into a store of the run (:func:`sakecli.core.landmarks.place_points`
    #: with ``store``) and return only a summary, instead of sending the rows back through the scheduler
    writes_rows = True

    def __init__(self, workers=2, scheduler=None):
        require_dask()
        from distributed import Client, LocalCluster

        self.cluster = None
        problem = scheduler_error(scheduler) if scheduler else workers_error(int(workers))
        if problem:
            raise SakeError(problem)
        if scheduler:
            check_scheduler(scheduler)  # bounded: reachable and speaking Dask, or a clear error
        try:
            if scheduler:
                self.client = Client(scheduler, timeout=CONNECT_TIMEOUT)
            else:
                with _main_script_hidden():
                    self.cluster = LocalCluster(
                        n_workers=int(workers),
                        threads_per_worker=1,
                        processes=True,
                        host="127.0.0.1",
                        dashboard_address=":0",
                    )
                self.client = Client(self.cluster)
        except (Exception, MemoryError) as exc:  # a worker that died at start: "Nanny failed to start", ...
            self.close()
            reason = f"{type(exc).__name__}: {str(exc)[:200]}"
            if scheduler:
                raise SakeError(
                    f"cannot reach the Dask scheduler at '{scheduler}' ({reason}); check the address and "
                    f"that the scheduler is running, or set engine.kind: local"
                ) from None
            raise SakeError(
                f"cannot start a local Dask cluster of {int(workers)} workers ({reason}); lower "
                f"engine.workers, or set engine.kind: local"
            ) from None

    def workers(self):
        """Number of workers the scheduler knows now."""
        return max(1, len(self.client.scheduler_info()["workers"]))

    def map_chunks(self, fn, X, bounds, shared, sink, progress=None, source=None, rows=False):
        """sink(i, fn(X[start:stop], shared)) for each chunk, run as tasks (at most a few per worker queued).

        ``shared`` is sent once, as a task whose result the workers fetch from each other.  With a
        ``source`` (or an X that is a :class:`~sakecli.io.sources.RowSource`) each task gets only its
        bounds and the source, which pickles as a file's path and format, and reads its rows itself;
        otherwise the client sends each chunk's rows.  ``rows``: fn also takes start and stop.
        """
        from distributed import as_completed

        from ..io.sources import is_source

        if source is None and is_source(X):
            source = X
        total = bounds[-1][1] if bounds else 0
        # sent once, as a task of its own: a worker that fetched it keeps it for every chunk, and where it was
        # lost with its workers the scheduler runs it again (scattered data would be gone for good)
        shared_future = self.client.submit(_shared, shared, key=f"sake-shared-{id(shared)}-{os.getpid()}", pure=False)
        window = IN_FLIGHT_PER_WORKER * self.workers()
        pending = iter(range(len(bounds)))
        futures, tries = {}, {}

        def submit(i):
            start, stop = bounds[i]
            tries[i] = tries.get(i, 0) + 1
            key = f"sake-{getattr(fn, '__name__', 'chunk')}-{id(futures)}-{i}-{tries[i]}"  # sake-place_chunk-...
            if source is not None:
                future = self.client.submit(
                    _run_source_chunk, fn, source, shared_future, start, stop, rows, key=key, pure=False
                )
            else:
                future = self.client.submit(
                    _run_chunk, fn, np.asarray(X[start:stop]), shared_future, start, stop, rows, key=key, pure=False
                )
            futures[future] = i
            return future

        def submit_next():
            i = next(pending, None)
            return None if i is None else submit(i)

        queue = as_completed([f for f in (submit_next() for _ in range(window)) if f is not None])
        done = 0
        for future in queue:
            i = futures.pop(future)
            try:
                result = future.result()
            except CancelledError:
                # the result was lost with the worker that held it, after Dask's own retries gave up on it
                # (seen with a worker killed between a task's end and the gather): the chunk runs again
                if tries[i] > LOST_RESUBMITS:
                    self._fail(futures, bounds[i], f"its result was lost with its worker {LOST_RESUBMITS + 1} times")
                queue.add(submit(i))
                continue
            except Exception as exc:
                self._fail(futures, bounds[i], f"{type(exc).__name__}: {exc}")
            sink(i, result)
            done += bounds[i][1] - bounds[i][0]
            if progress is not None:
                progress(done, total)
            nxt = submit_next()
            if nxt is not None:
                queue.add(nxt)

    def _fail(self, futures, bounds, reason):
        self._cancel(futures)
        raise SakeError(
            f"the Dask task of rows {bounds[0]}:{bounds[1]} failed ({reason}); finished artifacts are "
            f"kept; rerun the command to compute that stage again"
        ) from None

    def _cancel(self, futures):
        with contextlib.suppress(Exception):
            self.client.cancel(list(futures))

    def close(self):
        for thing in (getattr(self, "client", None), self.cluster):
            if thing is not None:
                with contextlib.suppress(Exception):
                    thing.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def require_dask():
    """Import the libraries of ``engine.kind: dask`` (distributed, and zarr: the placement's workers write their
    rows into a Zarr store), or raise :class:`~sakecli.extras.MissingExtraError` naming the ``[dask]`` extra."""
    from ..extras import require

    for module in ("distributed", "zarr"):
        require(module, "dask", "engine.kind 'dask'")


def is_distributed(kind="local", scheduler=None):
    """True when an ``engine`` config section runs its chunks on Dask (a scheduler address implies it)."""
    return kind == "dask" or bool(scheduler)


def make_engine(kind="local", workers=2, scheduler=None):
    """The engine of an ``engine`` config section (a scheduler address implies 'dask')."""
    if is_distributed(kind, scheduler):
        return DaskEngine(workers, scheduler)
    return LocalEngine()
