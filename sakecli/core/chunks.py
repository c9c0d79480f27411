"""Row chunks in this process: the engine the numerical core runs chunked work on unless given another.

:mod:`sakecli.run.engine` adds the Dask engine with the same ``map_chunks``
interface; the chunks and the arithmetic are the same whichever engine runs
them.
"""

import numpy as np


def call_chunk(fn, chunk, shared, start, stop, rows):
    """fn(chunk, shared), or fn(chunk, shared, start, stop) where ``rows`` asks for the chunk's bounds."""
    return fn(chunk, shared, start, stop) if rows else fn(chunk, shared)


class LocalEngine:
    """The chunks in this process, in order."""

    def map_chunks(self, fn, X, bounds, shared, sink, progress=None, source=None, rows=False):
        """sink(i, fn(X[start:stop], shared)) for each (start, stop) of ``bounds`` (``source`` is not needed
        here: X is read in this process; ``rows``: fn also takes start and stop)."""
        total = bounds[-1][1] if bounds else 0
        for i, (start, stop) in enumerate(bounds):
            sink(i, call_chunk(fn, np.asarray(X[start:stop]), shared, start, stop, rows))
            if progress is not None:
                progress(stop, total)

    def close(self):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def in_order(sink):
    """A ``sink(i, result)`` that hands results on in chunk order (buffering those that finish early)."""
    waiting = {}
    state = {"next": 0}

    def ordered(i, result):
        waiting[i] = result
        while state["next"] in waiting:
            sink(state["next"], waiting.pop(state["next"]))
            state["next"] += 1

    return ordered
