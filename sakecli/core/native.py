"""Long native calls that an interrupt need not wait for.

Python runs a signal handler only between bytecodes of the main thread, so
SIGINT or SIGTERM waits for a compiled kernel or a sparse factorization to
return, which at large K can take minutes.  :func:`call_interruptibly` runs
such a call in a worker thread while the main thread waits in short, signal-
interruptible joins: an interrupt unwinds the main thread at once (the call's
result is dropped; the worker, a daemon thread, ends with the process).  The
call must release the GIL (numba ``nogil=True``; :func:`kernel` compiles so),
else the main thread cannot run the handler until it returns.

The arithmetic is the same call with the same arguments, so the results are
the same bits.  Off the main thread (a Dask worker, a caller's thread) the
call is made directly.
"""

import contextlib
import functools
import signal
import threading

#: seconds between the main thread's checks while a native call runs (signals interrupt the wait at once)
POLL_SECONDS = 0.1

#: one token per call not finished yet
_running = set()
#: held by the worker thread while its call runs
_one_at_a_time = threading.Lock()


def abandoned_calls():
    """How many native calls are still running (after their caller was interrupted).

    A process that exits normally while one runs waits at exit for the
    compiled code; the command line ends with ``os._exit`` then (its files
    are already closed and its temporary files removed).
    """
    return len(_running)


#: whether a call that holds the GIL is ended by a signal's default action (set by the command line only)
_hard = {"on": False}


def end_on_signal_in_gil_calls(on=True):
    """While a native call that holds the GIL runs (``call_interruptibly(..., holds_gil=True)``), let SIGINT and
    SIGTERM end the process at once by their default action, as SIGKILL would (no Python handler can run
    until the call returns).  For a process whose files survive that (the command line: artifacts are
    replaced atomically, leftover temporary files are removed by the next run); off by default."""
    _hard["on"] = bool(on)


@contextlib.contextmanager
def _default_signal_actions():
    """SIGINT and SIGTERM at their default action inside the block (main thread only)."""
    saved = {sig: signal.signal(sig, signal.SIG_DFL) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in saved.items():
            signal.signal(sig, handler)


def call_interruptibly(fn, *args, holds_gil=False, **kwargs):
    """``fn(*args, **kwargs)``, run in a worker thread when called from the main thread.

    Returns what ``fn`` returns and raises what it raises; a signal handler
    that raises (KeyboardInterrupt) raises here, without waiting for ``fn``.
    ``holds_gil``: ``fn`` does not release the GIL (scikit-sparse's CHOLMOD
    factorization), so it runs in this thread, under the default signal
    actions when :func:`end_on_signal_in_gil_calls` is on.
    The wait is on an event, not ``Thread.join``: a join interrupted by a
    signal marks a running thread as stopped.
    """
    if threading.current_thread() is not threading.main_thread():
        return fn(*args, **kwargs)
    if holds_gil:  # the main thread could not run a handler while it runs
        if not _hard["on"]:
            return fn(*args, **kwargs)
        with _default_signal_actions():
            return fn(*args, **kwargs)
    outcome = []
    done = threading.Event()
    token = object()

    def run():
        try:
            with _one_at_a_time:  # after an abandoned call: a second parallel launch beside it would abort numba
                outcome.append((True, fn(*args, **kwargs)))
        except BaseException as exc:  # handed to the caller as it is
            outcome.append((False, exc))
        finally:
            _running.discard(token)
            done.set()

    _running.add(token)
    threading.Thread(target=run, name=f"sakecli-{getattr(fn, '__name__', 'call')}", daemon=True).start()
    while not done.wait(POLL_SECONDS):
        pass
    ok, value = outcome[0]
    if ok:
        return value
    raise value


def kernel(**options):
    """``numba.njit(nogil=True, cache=True, **options)`` for a kernel called from Python: each call runs
    through :func:`call_interruptibly`.  The compiled dispatcher is the wrapper's ``compiled``."""

    from numba import njit  # here, so that the command line imports this module without numba

    def wrap(fn):
        compiled = njit(nogil=True, cache=True, **options)(fn)

        @functools.wraps(fn)
        def entry(*args):
            return call_interruptibly(compiled, *args)

        entry.compiled = compiled
        return entry

    return wrap
