"""The placed rows of a distributed placement, kept in a Zarr folder of the run's output by the workers themselves.

The numerical core hands each chunk's rows to a row store (:func:`sakecli.core.landmarks.place_points`); this
one is the Zarr folder :data:`PLACED_ROWS_STORE` in the output folder, written by the Dask tasks where they
run, read back in row order with each chunk checked against its task's digest, and removed after.
"""

import json
import os
import shutil

from ..core.landmarks import PLACED, place_chunk, placed_digest
from ..errors import SakeError
from .safety import read_small_file

#: the folder in a run's output where a distributed engine's workers write the placed rows
PLACED_ROWS_STORE = ".placed-rows.zarr"

#: the attribute (name, value) of the root group of every store :func:`create_store` makes
ROW_STORE_MARKER = ("sakecli", "sakecli-placed-rows-1")


def create_store(path, n, fit, chunk_rows):
    """A Zarr store at ``path`` with the arrays of :data:`PLACED` for n rows, chunked by ``chunk_rows`` rows
    (one placement chunk per storage chunk, so tasks write apart)."""
    import zarr

    group = zarr.open_group(store=path, mode="w")
    group.attrs[ROW_STORE_MARKER[0]] = ROW_STORE_MARKER[1]  # by which a later run knows a stale one as its own
    for key, (dtype, cols) in PLACED.items():
        shape = (n, fit.Z.shape[1]) if cols else (n,)
        create = getattr(group, "create_array", None) or group.create_dataset  # zarr 3, zarr 2
        create(key, shape=shape, dtype=dtype, chunks=(chunk_rows,) + shape[1:])
    return group


def place_chunk_into(X_chunk, shared, start, stop):
    """:func:`place_chunk` of rows start:stop, written into the Zarr store of ``shared = (fit, store)``.

    Returns
    -------
    (int, str): the chunk's snapped points and :func:`placed_digest` of its rows
    """
    import zarr

    fit, store = shared
    res = place_chunk(X_chunk, fit)
    group = zarr.open_group(store=store, mode="r+")
    for key in PLACED:
        group[key][start:stop] = res[key]
    return int(res["snapped"].sum()), placed_digest(res)


def stored_chunks(written):
    """(start, stop, {name: rows}) of each chunk of a store the tasks wrote (:func:`place_points` with
    ``store``), read back in row order, one chunk at a time, each checked against its task's digest.

    Raises
    ------
    SakeError when a chunk read back is not the one its task wrote: the workers wrote into a folder the
    client does not see (each host its own disk).
    """
    import zarr

    group = zarr.open_group(store=written["store"].path, mode="r")
    for (start, stop), digest in zip(written["bounds"], written["digests"]):
        try:
            placed = {key: group[key][start:stop] for key in PLACED}
        except Exception:  # a damaged chunk: its codec's error (Zstd, ...), any type; the same refusal
            placed = None
        if placed is None or placed_digest(placed) != digest:
            raise SakeError(
                f"the rows {start}:{stop} the Dask workers wrote into '{written['store'].path}' are not the "
                f"ones read back here: the workers write into the output folder, so it must be on "
                f"storage every worker sees at the same path (as data.path), or set engine.kind: local"
            )
        yield start, stop, placed


class ZarrRows:
    """The row store of :func:`sakecli.core.landmarks.place_points` at the Zarr folder ``path``.

    Parameters
    ----------
    path : str, the folder (created by :meth:`create`, removed by :meth:`remove`)
    """

    #: the task each worker runs on its chunk (a module function: Dask pickles it by name)
    place_into = staticmethod(place_chunk_into)

    def __init__(self, path):
        self.path = path

    def create(self, n, fit, chunk_rows):
        """The arrays of :data:`sakecli.core.landmarks.PLACED` for n rows (:func:`create_store`)."""
        return create_store(self.path, n, fit, chunk_rows)

    def shared(self, fit):
        """What every task receives beside its rows: the fit and this store's folder."""
        return fit, self.path

    def read_back(self, written):
        """Each chunk the tasks wrote, in row order, checked against its digest (:func:`stored_chunks`)."""
        return stored_chunks(written)

    def remove(self):
        """Remove the folder (after the rows are read back, or after a failure)."""
        shutil.rmtree(self.path, ignore_errors=True)


def row_store_in(output):
    """The row store of a run whose output folder is ``output``."""
    return ZarrRows(os.path.join(os.path.abspath(output), PLACED_ROWS_STORE))


def remove_stale_row_store(output):
    """Remove the workers' row folder a killed run left in ``output`` (:data:`PLACED_ROWS_STORE`): a real folder
    (not a link) whose Zarr group carries :data:`ROW_STORE_MARKER`."""
    path = os.path.join(output, PLACED_ROWS_STORE)
    if os.path.islink(path) or not os.path.isdir(path):
        return
    raw = read_small_file(os.path.join(path, "zarr.json"), 1 << 16) or read_small_file(
        os.path.join(path, ".zattrs"), 1 << 16
    )
    try:
        meta = json.loads(raw.decode()) if raw is not None else {}
    except (ValueError, UnicodeDecodeError):
        return
    attrs = meta.get("attributes", meta) if isinstance(meta, dict) else {}
    if isinstance(attrs, dict) and attrs.get(ROW_STORE_MARKER[0]) == ROW_STORE_MARKER[1]:
        shutil.rmtree(path, ignore_errors=True)
