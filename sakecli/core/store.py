"""The estimator's store: every step of the chain computed in memory, nothing written, one call's results kept.

The command line's store (:class:`sakecli.run.store.ArtifactStore`) has the same ``step`` and gives the same bits;
neither makes a decision about the embedding (:mod:`sakecli.core.embed` does)."""

import time

import numpy as np

from .steps.results import RESULTS


class MemoryWriter:
    """The writer a streamed step is given by :class:`MemoryStore`: rows gathered into arrays."""

    def __init__(self):
        self.datasets = {}
        self._rows = {}

    def create(self, name, shape, dtype):
        self.datasets[name] = np.empty(tuple(int(v) for v in shape), dtype)
        self._rows[name] = 0

    def append(self, name, block):
        start = self._rows[name]
        block = np.asarray(block)
        self.datasets[name][start : start + block.shape[0]] = block
        self._rows[name] = start + block.shape[0]

    def put(self, name, array):
        self.datasets[name] = np.asarray(array)

    def read(self, name, start, stop):
        """Rows start:stop of a dataset already appended."""
        return self.datasets[name][start:stop]


class Silent:
    """The reporter of a front end that prints nothing (the estimator words its warnings itself)."""

    def log(self, message):
        pass

    def warn(self, message):
        pass

    def progress(self, label):
        return None

    def solver_progress(self):
        return None


class MemoryStore:
    """The store of an in-memory embedding: every step is computed, nothing is written.

    Results are kept for the one call they belong to, keyed by step, params and
    inputs, so that going back to an earlier attempt of the (k, K) retry costs
    nothing.
    """

    def __init__(self):
        self._results = {}
        self.seconds = {}  # step -> wall seconds of its latest computation

    #: whether a step of this call was computed or restored rather than found as an earlier call left it
    #: (always, here); with none, the (k, K) retry is not run again: the result is the one an earlier call kept
    computed = True

    def step(self, name, params, inputs, compute, streamed=False):
        """The result of step ``name``: computed once per (params, inputs).

        Parameters
        ----------
        name : str, one of :data:`sakecli.core.steps.STEP_NAMES`
        params : dict, {config key: resolved value} the result depends on
        inputs : dict, {input name: its result (:mod:`sakecli.core.steps.results`), or None for the data}
        compute : callable; ``compute()`` -> (datasets, attrs), or for a streamed step ``compute(writer)`` -> attrs
        streamed : bool, the step writes its datasets row block by row block through a writer
        """
        key = (name, repr(sorted(params.items())), tuple(id(v) for v in inputs.values()))
        if key not in self._results:
            start = time.perf_counter()
            if streamed:
                writer = MemoryWriter()
                attrs = compute(writer)
                self._results[key] = RESULTS[name].from_parts(writer.datasets, attrs)
            else:
                self._results[key] = RESULTS[name].from_parts(*compute())
            self.seconds[name] = time.perf_counter() - start
        return self._results[key]

    def warm_start(self, n):
        """No previous embedding to start the eigensolver from."""
        return None
