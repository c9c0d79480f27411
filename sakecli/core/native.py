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
import time

#: seconds between the main thread's checks while a native call runs (signals interrupt the wait at once)
POLL_SECONDS = 0.1

#: how often a call that holds the GIL looks whether the main thread waits for the interrupts yet
WAIT_POLL_SECONDS = 0.0005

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


#: the interrupts a call that holds the GIL must not lose
INTERRUPTS = (signal.SIGINT, signal.SIGTERM)
#: the signal by which such a call's thread says it has returned (sent to the main thread only, blocked there)
_RETURNED = signal.SIGRTMAX - 1
_waiter = {}


def _native_waiter():
    """(wait, sigset): ``wait(address of sigset, _RETURNED, waiting)``, compiled without the GIL, sets
    ``waiting[0]`` and waits for a signal of the set; :data:`_RETURNED` returns 0, SIGINT or SIGTERM ends the
    process by its default action at once."""
    if not _waiter:
        import ctypes

        from numba import njit, types

        sigtimedwait = types.ExternalFunction("sigtimedwait", types.intc(types.intp, types.intp, types.intp))
        disposition = types.ExternalFunction("signal", types.intp(types.intc, types.intp))
        sigmask = types.ExternalFunction("pthread_sigmask", types.intc(types.intc, types.intp, types.intp))
        raise_ = types.ExternalFunction("raise", types.intc(types.intc))

        @njit(nogil=True, cache=True)
        def wait(sigset, returned, waiting):
            waiting[0] = 1
            while True:
                sig = sigtimedwait(sigset, 0, 0)  # -1: another signal's handler ran (EINTR); wait again
                if sig == returned:
                    return 0
                if sig > 0:  # an interrupt: its default action, whatever handler native code installed
                    disposition(sig, 0)  # SIG_DFL
                    sigmask(1, sigset, 0)  # SIG_UNBLOCK
                    raise_(sig)
                    return sig

        libc = ctypes.CDLL(None)
        sigset = ctypes.create_string_buffer(256)  # a sigset_t is 128 bytes on Linux
        libc.sigemptyset(sigset)
        for sig in (*INTERRUPTS, _RETURNED):
            libc.sigaddset(sigset, int(sig))
        _waiter.update(wait=wait, sigset=sigset, address=ctypes.addressof(sigset))
    return _waiter["wait"], _waiter["address"]


def _call_holding_gil(fn, args, kwargs):
    """``fn(*args, **kwargs)`` for a call that holds the GIL, without losing an interrupt that comes meanwhile.

    Native code may install its own handler for a while: METIS (CHOLMOD's ordering) catches SIGTERM and
    SIGABRT with a ``longjmp`` out of the ordering, so a SIGTERM then was swallowed and the factorization went
    on with another ordering.  So the interrupts are blocked in the main thread and in the call's thread,
    and the main thread waits for them with ``sigtimedwait``, which takes a signal whatever its handler:
    with :func:`end_on_signal_in_gil_calls` on, in compiled code that needs no GIL, so the process ends by
    the signal's default action at once; else in Python, and the signal is delivered to its handler once the
    call has returned.
    """
    import numpy as np

    outcome = []
    main = threading.get_ident()
    hard = _hard["on"]
    waiting = np.zeros(1, np.int64)  # set once the main thread waits: from then on it takes every interrupt
    wait, sigset = None, None
    if hard:
        try:
            wait, sigset = _native_waiter()
        except Exception:  # noqa: BLE001 (no compiled waiter here: the signal waits for the call's end instead)
            hard = False
    watched = {*INTERRUPTS, _RETURNED}
    caught = []

    def run():
        try:
            while not waiting[0]:  # an interrupt before the main thread waits could go to a thread of a
                time.sleep(WAIT_POLL_SECONDS)  # native library, and into a handler installed there meanwhile
            outcome.append((True, fn(*args, **kwargs)))
        except BaseException as exc:  # handed to the caller as it is
            outcome.append((False, exc))
        finally:
            signal.pthread_kill(main, _RETURNED)

    with _default_signal_actions() if hard else contextlib.nullcontext():
        old_mask = signal.pthread_sigmask(signal.SIG_BLOCK, watched)
        try:
            worker = threading.Thread(target=run, name=f"sakecli-{getattr(fn, '__name__', 'call')}", daemon=True)
            worker.start()  # inherits the blocked interrupts: native handlers never run in it
            if hard:
                wait(sigset, int(_RETURNED), waiting)
            else:
                waiting[0] = 1
                while (sig := signal.sigwait(watched)) != _RETURNED:
                    caught.append(sig)
            worker.join()
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)
    if caught:
        signal.raise_signal(caught[0])
    ok, value = outcome[0]
    if ok:
        return value
    raise value


def call_interruptibly(fn, *args, holds_gil=False, **kwargs):
    """``fn(*args, **kwargs)``, run in a worker thread when called from the main thread.

    Returns what ``fn`` returns and raises what it raises; a signal handler
    that raises (KeyboardInterrupt) raises here, without waiting for ``fn``.
    ``holds_gil``: ``fn`` does not release the GIL (scikit-sparse's CHOLMOD
    factorization), so no handler can run while it runs: the interrupts are
    taken by :func:`_call_holding_gil` (the process ends at once when
    :func:`end_on_signal_in_gil_calls` is on, else the handler runs once the
    call has returned).
    The wait is on an event, not ``Thread.join``: a join interrupted by a
    signal marks a running thread as stopped.
    """
    if threading.current_thread() is not threading.main_thread():
        return fn(*args, **kwargs)
    if holds_gil:  # the main thread could not run a handler while it runs
        return _call_holding_gil(fn, args, kwargs)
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
