"""Checks of the points and the ground truth a config names, before any step: finite real numbers, enough distinct rows, the truth's shape."""

import numpy as np

from ..core.graph import check_dynamic_range
from ..errors import DataError


def check_real(A, what):
    """Refuse arrays that are not real numbers (complex, strings, objects)."""
    if np.iscomplexobj(A):
        raise DataError(
            f"{what} is complex (dtype {A.dtype}); give real coordinates, e.g. the real and "
            f"imaginary parts as separate columns"
        )
    if A.dtype == object or not np.issubdtype(A.dtype, np.number):
        raise DataError(f"{what} must be numeric, got dtype {A.dtype}")


def check_points(X, what="the data", min_points=2):
    """Validate a point matrix: 2-D, real, finite, in range, at least ``min_points`` rows.

    Returns
    -------
    (n, D) float array (float32 kept, anything else as float64)
    """
    X = np.asarray(X)
    check_real(X, what)
    _check_shape(X.shape, what, min_points)
    if X.dtype != np.float32:
        X = X.astype(np.float64)
    _refuse_bad_rows(np.flatnonzero(~np.isfinite(X).all(axis=1)), what)
    check_dynamic_range(X, what)
    return X


def _check_shape(shape, what, min_points):
    """The shape rules of :func:`check_points` (2-D, at least ``min_points`` rows and one column)."""
    if len(shape) == 1:
        raise DataError(
            f"{what} is 1-D (shape {shape}); give an (n points x D coordinates) array, "
            f"e.g. X.reshape(-1, 1) for scalars"
        )
    if len(shape) != 2:
        raise DataError(f"{what} must be an (n points x D coordinates) array, got shape {shape}")
    if shape[0] < min_points or shape[1] < 1:
        raise DataError(
            f"{what} is empty or too small (shape {shape}); it needs at least {min_points} "
            f"point{'s' if min_points > 1 else ''}"
        )


def _refuse_bad_rows(rows, what, count=None):
    """Raise for rows with NaN or inf values (``rows``: the first of them, ``count``: how many in all)."""
    count = len(rows) if count is None else count
    if count:
        shown = ", ".join(str(r) for r in rows[:5]) + (", ..." if count > 5 else "")
        raise DataError(f"{what} has {count} rows with NaN or inf values (rows {shown}); remove or repair them")


def check_source(source, what="the data", min_points=2):
    """:func:`check_points` of a :class:`~sakecli.io.sources.RowSource`, one block at a time.

    The same rules and messages; memory is one block (:meth:`RowSource.block_rows`).  Sets
    ``source.column_min`` and ``source.column_max`` (D,) on the way.

    Returns
    -------
    the source
    """
    check_real(np.empty(0, source.stored_dtype), what)
    _check_shape(source.shape, what, min_points)
    bad, count = [], 0
    low = np.full(source.shape[1], np.inf)
    high = np.full(source.shape[1], -np.inf)
    for start, _, block in source.blocks():
        rows = np.flatnonzero(~np.isfinite(block).all(axis=1))
        count += rows.size
        if len(bad) < 5:
            bad.extend((start + rows[: 5 - len(bad)]).tolist())
        if not count:
            low, high = np.minimum(low, block.min(axis=0)), np.maximum(high, block.max(axis=0))
    _refuse_bad_rows(bad, what, count)
    check_dynamic_range(np.vstack([low, high]), what)  # the same figures as on the whole matrix
    source.column_min, source.column_max = low, high
    return source


def check_truth(U, n, what):
    """Ground truth as an (n, d') float array: real, finite, one row per point."""
    U = np.asarray(U)
    check_real(U, what)
    U = U.astype(float)
    if U.ndim == 1:
        U = U[:, None]
    if U.ndim != 2 or U.shape[0] != n:
        raise DataError(f"{what} has shape {U.shape} for {n} points; it needs one row per point")
    if not np.isfinite(U).all():
        raise DataError(f"{what} holds NaN or inf values")
    return U


def check_truth_source(U, n, what):
    """:func:`check_truth` of a :class:`~sakecli.io.sources.RowSource`, one block at a time (the same
    rules and messages); returns the source."""
    check_real(np.empty(0, U.stored_dtype), what)
    if U.shape[0] != n:
        raise DataError(f"{what} has shape {U.shape} for {n} points; it needs one row per point")
    for _, _, block in U.blocks():
        if not np.isfinite(block).all():
            raise DataError(f"{what} holds NaN or inf values")
    return U
