"""Quality measures of an embedding against ground truth (docs/design.md names)."""

import numpy as np


def affine_error(Z, U):
    """min over affine maps of ||Z A + b - U||_F / ||U - mean(U)||_F.

    Parameters
    ----------
    Z : (n, d) embedding
    U : (n, d') ground-truth intrinsic coordinates
    """
    Z = np.asarray(Z, float)
    U = np.asarray(U, float)
    Zc = Z - Z.mean(axis=0)
    Uc = U - U.mean(axis=0)
    A, *_ = np.linalg.lstsq(Zc, Uc, rcond=None)
    return float(np.linalg.norm(Zc @ A - Uc) / np.linalg.norm(Uc))


def rigid_fit(Z, U):
    """Best rotation/reflection R and translation (no scale) with Z R + t ~ U."""
    Z = np.asarray(Z, float)
    U = np.asarray(U, float)
    zm, um = Z.mean(axis=0), U.mean(axis=0)
    M = (Z - zm).T @ (U - um)
    W, _, Vt = np.linalg.svd(M, full_matrices=False)
    R = W @ Vt
    return R, um - zm @ R


def rigid_error(Z, U):
    """min over rigid motions (rotation/reflection + translation) of ||Z R + t - U||_F / ||U - mean(U)||_F."""
    R, t = rigid_fit(Z, U)
    Uc = np.asarray(U, float) - np.mean(U, axis=0)
    return float(np.linalg.norm(np.asarray(Z, float) @ R + t - U) / np.linalg.norm(Uc))


def affine_error_chunked(read, n, chunk=1 << 20):
    """:func:`affine_error` of arrays too large to hold, read in chunks (three passes, no size-n array).

    Pass 1 finds the means, pass 2 the centred cross products Zc^T Zc and
    Zc^T Uc (hence A), pass 3 sums ||Zc A - Uc||^2 and ||Uc||^2 directly, so
    no cancellation of large sums enters the (small) residual.

    Parameters
    ----------
    read : callable, ``read(start, stop)`` -> (Z rows (stop - start, d), U rows (stop - start, d'))
    n : int, number of rows
    chunk : int, rows per read

    Returns
    -------
    float
    """
    bounds = _bounds(n, chunk)
    zm, um = _chunked_means(read, bounds, n)
    d, e = zm.size, um.size
    zz, zu = np.zeros((d, d)), np.zeros((d, e))
    for b in bounds:
        Z, U = read(*b)
        Zc, Uc = np.asarray(Z, float) - zm, np.asarray(U, float) - um
        zz += Zc.T @ Zc
        zu += Zc.T @ Uc
    A = np.linalg.lstsq(zz, zu, rcond=None)[0]
    residual = total = 0.0
    for b in bounds:
        Z, U = read(*b)
        Zc, Uc = np.asarray(Z, float) - zm, np.asarray(U, float) - um
        residual += float(np.sum((Zc @ A - Uc) ** 2))
        total += float(np.sum(Uc * Uc))
    return float(np.sqrt(residual / total))


def rigid_error_chunked(read, n, chunk=1 << 20):
    """:func:`rigid_error` of arrays too large to hold, read in chunks (three passes, no size-n array).

    Pass 1 finds the means, pass 2 the centred cross product (Z - zm)^T (U - um), whose SVD gives the
    rotation (:func:`rigid_fit`), pass 3 sums the residual and ||U - um||^2.  Parameters and result as
    :func:`affine_error_chunked`.
    """
    bounds = _bounds(n, chunk)
    zm, um = _chunked_means(read, bounds, n)
    M = np.zeros((zm.size, um.size))
    for b in bounds:
        Z, U = read(*b)
        M += (np.asarray(Z, float) - zm).T @ (np.asarray(U, float) - um)
    W, _, Vt = np.linalg.svd(M, full_matrices=False)
    R = W @ Vt
    t = um - zm @ R
    residual = total = 0.0
    for b in bounds:
        Z, U = read(*b)
        U = np.asarray(U, float)
        residual += float(np.sum((np.asarray(Z, float) @ R + t - U) ** 2))
        total += float(np.sum((U - um) ** 2))
    return float(np.sqrt(residual / total))


def _bounds(n, chunk):
    """[(start, stop)] of the reads of the chunked errors."""
    return [(start, min(n, start + chunk)) for start in range(0, n, chunk)]


def _chunked_means(read, bounds, n):
    """(mean of Z (d,), mean of U (d',)) over the rows that ``read`` gives chunk by chunk (one pass)."""
    zsum = usum = 0.0
    for b in bounds:
        Z, U = read(*b)
        zsum = zsum + np.asarray(Z, float).sum(axis=0)
        usum = usum + np.asarray(U, float).sum(axis=0)
    return np.atleast_1d(zsum / n), np.atleast_1d(usum / n)
