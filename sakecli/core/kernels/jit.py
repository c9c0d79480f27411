"""The one line a process prints when it compiles a sakecli kernel that numba's cache lacks.

Apart from :mod:`sakecli.cli.compile_kernels` (which imports every front end to compile their kernels), so that
the stages can install it without depending on them.  Changes no result.
"""

import sys
import threading

#: the one line a process prints when it compiles a kernel (see :func:`announce_first_compile`)
COLD_CACHE_LINE = (
    "sakecli: compiling the numerical kernels (numba; once per install, {seconds} in all, "
    "cached on disk afterwards); `sake compile` compiles them ahead of the first fit"
)
#: the one-time compile of every kernel (:func:`compile_all` on an empty cache: 156 s user + 8 s system CPU,
#: measured with /usr/bin/time on a 2-core machine; benchmarks/results/first_fit.md)
COMPILE_SECONDS = "up to about 160 s of CPU time"

notice_state = {"installed": False, "said": False}
_announce_lock = threading.Lock()


def is_sakecli_kernel(data):
    """True for a cached sakecli kernel; not for a function made inside another (the CLI's signal waiter in
    :mod:`sakecli.core.native` closes over its foreign functions, so numba compiles it in every process)."""
    func = getattr((data or {}).get("dispatcher"), "py_func", None)
    module = getattr(func, "__module__", "") or ""
    return module.startswith("sakecli.") and "<locals>" not in (getattr(func, "__qualname__", "") or "")


def announce_first_compile(stream=None):
    """From now on, print :data:`COLD_CACHE_LINE` once on ``stream`` (stderr) when this process compiles a
    sakecli kernel that numba's cache did not hold.  Idempotent; costs nothing while the cache is warm."""
    with _announce_lock:
        if notice_state["installed"]:
            return
        notice_state["installed"] = True
    from numba.core import event

    class Listener(event.Listener):
        def on_start(self, ev):
            if notice_state["said"] or not is_sakecli_kernel(ev.data):
                return
            notice_state["said"] = True
            print(COLD_CACHE_LINE.format(seconds=COMPILE_SECONDS), file=stream or sys.stderr, flush=True)

        def on_end(self, ev):
            pass

    event.register("numba:compile", Listener())
