"""Interrupts of the ``sake`` command: SIGINT and SIGTERM unwind from sakecli's own code only, and end it with 130.

Inside a native library's callback (numba's cache loader, h5py's writes) or a finalizer, a raised
KeyboardInterrupt would crash the process or be dropped, so it is retried a moment later by a SIGALRM timer."""

import os
import signal
import sys

#: code an interrupt must not unwind: callbacks that native code makes into Python (numba's cache
#: loader, llvmlite's object cache, h5py); a KeyboardInterrupt raised there crashes the process
NATIVE_CALLBACK_PATHS = tuple(os.sep + name + os.sep for name in ("numba", "llvmlite", "h5py"))


#: code run by the garbage collector, where an exception is printed and dropped ("Exception ignored")
GC_CALLBACK_FILES = ("weakref.py", "_weakrefset.py")


#: how soon an interrupt that arrived inside such a callback is tried again
INTERRUPT_RETRY_SECONDS = 0.05


def in_native_callback(frame):
    """True when the Python stack holds a frame of a native library's callback or of a finalizer."""
    # HDF5 calls back into sakecli.io.safety only once an artifact is written (it is loaded with the stage layer)
    safety = sys.modules.get("sakecli.io.safety")
    HDF5_CALLBACKS = safety.HDF5_CALLBACKS if safety is not None else frozenset()
    while frame is not None:
        path, name = frame.f_code.co_filename, frame.f_code.co_name
        if (
            any(part in path for part in NATIVE_CALLBACK_PATHS)
            or name == "__del__"
            or os.path.basename(path) in GC_CALLBACK_FILES
            or (path, name) in HDF5_CALLBACKS
        ):
            return True
        frame = frame.f_back
    return False


#: the exit of the console command (:func:`console_main`): has the command returned, has an interrupt
#: arrived
console_state = {"finished": False, "caught": False}


#: set while an interrupt waits to be retried (the SIGALRM timer is then ours)
retry_pending = []


def interrupt(signum, frame):
    """SIGINT and SIGTERM unwind like Ctrl-C (a half-written temporary file is removed), but only from
    sakecli's own code: inside a native library's callback the interrupt is retried a moment later."""
    console_state["caught"] = True  # counted even when the command ends before the retry
    if in_native_callback(frame):
        if not retry_pending:
            retry_pending.append(signal.signal(signal.SIGALRM, interrupt))
        signal.setitimer(signal.ITIMER_REAL, INTERRUPT_RETRY_SECONDS)
        return
    stop_retry()
    raise KeyboardInterrupt


def stop_retry():
    """Cancel a pending retry and give SIGALRM back."""
    if retry_pending:
        signal.setitimer(signal.ITIMER_REAL, 0)
        old = retry_pending.pop()
        signal.signal(signal.SIGALRM, old if old is not None else signal.SIG_DFL)


#: the one line of an interrupted `sake` (exit code 130)
INTERRUPTED = "Interrupted: finished artifacts are kept; `sake run` continues from them."


#: the signals that interrupt `sake`
INTERRUPTS = (signal.SIGINT, signal.SIGTERM)


def console_interrupt(signum, frame):
    """SIGINT / SIGTERM outside a command: an interrupt as :func:`interrupt` until the command has
    returned; after that only counted (the exit code becomes 130), so nothing is raised into the code
    that runs while the process winds down."""
    console_state["caught"] = True
    if not console_state["finished"]:
        interrupt(signum, frame)


def exit_now_if_native_calls_run(code):
    """End the process at once when an interrupted compiled call still runs (see core/native.py): a normal
    exit would wait for it.  Everything sakecli opened is closed by now and its temporary files are gone."""
    from ..core.native import abandoned_calls

    if abandoned_calls():
        stop_retry()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
