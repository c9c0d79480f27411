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
