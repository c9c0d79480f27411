"""The compiled (numba) kernels: compiled ahead by ``sake compile``, announced when a process compiles them.

numba compiles a kernel the first time it is called with a new signature and,
with ``cache=True`` (every kernel of :mod:`sakecli.core`), stores the machine
code on disk: next to the sources (``__pycache__``) or under ``NUMBA_CACHE_DIR``
when that is set.  :func:`compile_all` calls every kernel a front end can reach
through small fits, placements and deformations, so that the first real fit of
an install loads them instead of compiling them.  A process that compiles a
kernel anyway says so once on stderr (:func:`announce_first_compile`; numba's
own ``numba:compile`` event, which fires only when the cache has no code for a
call, so the check costs nothing).
"""

import importlib
import os
import threading
import time

from ..core.kernels.jit import is_sakecli_kernel, notice_state

#: the modules of :mod:`sakecli.core` that hold compiled kernels
KERNEL_MODULES = (
    "kernels.dijkstra",
    "kernels.local",
    "kernels.assemble",
    "kernels.denoise",
    "kernels.placement",
    "precomputed",
    "deform.refine",
)

#: kernels no front end calls: the reference implementations the tests check the compiled placement against
#: (:func:`sakecli.core.transform.transform_chunk`, tests/core/test_placement_kernels.py)
REFERENCE_KERNELS = (
    "kernels.local._seeded_adjacency",
    "kernels.local._affine_weights",
    "kernels.local._curvature_gram",
    "kernels.local.local_squared_distances",
    "kernels.local.placement_kernel",
)


def kernel_dispatchers(reference=False):
    """{'module.name': numba dispatcher} of every compiled kernel of :data:`KERNEL_MODULES` (imports them) that a
    front end calls (``reference``: also :data:`REFERENCE_KERNELS`)."""
    from numba.core.registry import CPUDispatcher

    found = {}
    for name in KERNEL_MODULES:
        module = importlib.import_module(f"sakecli.core.{name}")
        for attr, value in vars(module).items():
            dispatcher = getattr(value, "compiled", value)  # a sakecli.core.native.kernel wraps its dispatcher
            if isinstance(dispatcher, CPUDispatcher) and dispatcher.py_func.__module__ == module.__name__:
                if dispatcher.targetoptions.get("inline") == "always":
                    continue  # compiled into its callers only
                if f"{name}.{attr}" in REFERENCE_KERNELS and not reference:
                    continue
                found[f"{name}.{attr}"] = dispatcher
    return found


def cache_folder():
    """The folder where numba caches sakecli's kernels (it honours ``NUMBA_CACHE_DIR``)."""
    dispatcher = next(iter(kernel_dispatchers().values()))
    return dispatcher._cache._cache_path


def cached_kernels():
    """(cached, total): how many of :func:`kernel_dispatchers` have compiled code in numba's cache that this
    numba and these sources can load (each kernel's index file is read; no machine code is loaded)."""
    dispatchers = kernel_dispatchers()
    cached = 0
    for dispatcher in dispatchers.values():
        index_file = dispatcher._cache._cache_file
        # numba's own check: an index written by another numba version or for other sources reads as empty
        cached += bool(os.path.exists(index_file._index_path) and index_file._load_index())
    return cached, len(dispatchers)


def compiled_in_this_process():
    """{'module.name': number of signatures compiled (not loaded from the cache) by this process}."""
    out = {}
    for name, dispatcher in kernel_dispatchers(reference=True).items():
        misses = sum(dispatcher.stats.cache_misses.values())
        if misses:
            out[name] = misses
    return out


def _embedding_workloads():
    """(label, callable) of the work that reaches every kernel of the embedding's front ends."""
    import numpy as np

    from ..data.generators import swiss_roll
    from ..estimator import SAKE

    X, _ = swiss_roll(1000, seed=0, height=5.0)
    state = {}

    def clean():
        state["model"] = SAKE().fit(X)

    def options():
        SAKE(smooth=True).fit(X[:400])
        SAKE(geodesic_correction=False).fit(X[:400])

    def noisy():
        SAKE().fit(swiss_roll(1000, seed=0, height=5.0, noise=0.3)[0])

    def landmarks():
        SAKE(landmarks=300).fit(swiss_roll(1500, seed=1, height=5.0)[0])

    def transform():
        state["model"].transform(X[:200] + 0.01)

    def precomputed():
        from sklearn.neighbors import kneighbors_graph

        SAKE(metric="precomputed").fit(kneighbors_graph(X[:600], 12, mode="distance"))

    def dimension():
        from ..core.dimension import estimate_dimension
        from ..params import EmbedOptions

        estimate_dimension(np.ascontiguousarray(X[:600]), EmbedOptions())

    return [
        ("embedding: graph, neighborhoods, local, assemble, isometric finish", clean),
        ("embedding options: smooth, no geodesic correction", options),
        ("denoise (noisy data)", noisy),
        ("landmark placement", landmarks),
        ("transform (new points)", transform),
        ("precomputed distances", precomputed),
        ("intrinsic dimension", dimension),
    ]


def _deform_workloads():
    """(label, callable) of the work that reaches every kernel of the deformation."""
    import numpy as np

    from ..core.deform.mesh import bar_mesh
    from ..deformation import Deformer, deform

    V, F = bar_mesh(segments=12)
    bottom = np.flatnonzero(V[:, 2] < 0.2)
    top = np.flatnonzero(V[:, 2] > V[:, 2].max() - 0.2)
    H = np.concatenate([bottom, top])
    T = np.concatenate([V[bottom], V[top] + [0.3, 0.0, 0.0]])

    def mesh():
        deform(V, H, T, faces=F, poles=8, refine=2)

    def points():
        deform(V, H, T, poles=8, refine=2)

    def bending():
        deform(V, H, T, faces=F, refine=2, w_b=1.0)

    def frames():
        # a jump from the rest shape, then a small step: both starts, their energies, the accelerated refinement
        deformer = Deformer(V, H, faces=F, poles=8)
        for t in (0.3, 0.32):
            deformer.update(np.concatenate([V[bottom], V[top] + [t, 0.0, 0.0]]))

    return [
        ("deform a mesh: poles, refine", mesh),
        ("deform a point set: poles, refine", points),
        ("deform with bending stiffness", bending),
        ("deform frames: Deformer updates", frames),
    ]


class _CompileTimes:
    """Seconds numba spends compiling each sakecli kernel, outermost compilations only (a kernel's callees
    compile inside it and count towards it), from the ``numba:compile`` events."""

    def __init__(self):
        from numba.core import event

        self.seconds, self._open = {}, threading.local()
        times = self

        class Listener(event.Listener):
            def on_start(self, ev):
                stack = times._stack()
                stack.append(time.perf_counter())

            def on_end(self, ev):
                stack = times._stack()
                started = stack.pop()
                if not stack and is_sakecli_kernel(ev.data):
                    py_func = ev.data["dispatcher"].py_func
                    name = f"{py_func.__module__.rsplit('.', 1)[-1]}.{py_func.__name__}"
                    times.seconds[name] = times.seconds.get(name, 0.0) + time.perf_counter() - started

        self.listener = Listener()
        event.register("numba:compile", self.listener)

    def _stack(self):
        if not hasattr(self._open, "stack"):
            self._open.stack = []
        return self._open.stack

    def close(self):
        from numba.core import event

        event.unregister("numba:compile", self.listener)

    def slowest(self, count=5):
        """'name s, ...' of the ``count`` kernels that took longest to compile."""
        top = sorted(self.seconds.items(), key=lambda kv: -kv[1])[:count]
        return ", ".join(f"{name} {seconds:.1f} s" for name, seconds in top)


def compile_all(report=None):
    """Compile (or load from numba's cache) every kernel a front end can reach; returns the seconds taken.

    ``report(line)`` gets one line per group of work: its seconds and the kernels it compiled.
    """
    report = report or (lambda line: None)
    notice_state["said"] = True  # this is the compilation the line would announce
    report(f"numba cache    {cache_folder()}")
    start = time.perf_counter()
    seen = {}
    import warnings

    times = _CompileTimes()
    for label, work in _embedding_workloads() + _deform_workloads():
        t0 = time.perf_counter()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # the small inputs' result warnings are not the point here
                work()
        except BaseException:
            times.close()
            raise
        compiled = compiled_in_this_process()
        new = {k: n - seen.get(k, 0) for k, n in compiled.items() if n > seen.get(k, 0)}
        seen = compiled
        count = sum(new.values())
        names = f" ({', '.join(sorted(new))})" if new else " (all loaded from the cache)"
        report(
            f"compiled       {label}: {count} kernel signature{'s' if count != 1 else ''} in "
            f"{time.perf_counter() - t0:.1f} s{names}"
        )
    times.close()
    if times.seconds:
        report(f"slowest        {times.slowest()} (of {sum(times.seconds.values()):.1f} s compiling)")
    cached, total = cached_kernels()
    report(f"cached         {cached} of {total} kernels")
    return time.perf_counter() - start
