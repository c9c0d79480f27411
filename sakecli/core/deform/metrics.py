"""Quality measures of a deformation: enclosed volume, edge-length change, roundness of a section."""

import numpy as np


def mesh_volume(X, faces):
    """Signed volume enclosed by a closed triangle mesh (divergence theorem)."""
    a, b, c = X[faces[:, 0]], X[faces[:, 1]], X[faces[:, 2]]
    return float(np.einsum("fk,fk->f", a, np.cross(b, c)).sum() / 6.0)


def edge_length_change(X0, X1, edges):
    """RMS of the relative edge-length changes |l1 - l0| / l0."""
    l0 = np.linalg.norm(X0[edges[:, 1]] - X0[edges[:, 0]], axis=1)
    l1 = np.linalg.norm(X1[edges[:, 1]] - X1[edges[:, 0]], axis=1)
    return float(np.sqrt(np.mean(((l1 - l0) / np.maximum(l0, 1e-300)) ** 2)))


def section_roundness(points):
    """min / max distance of a cross-section's points (c, 3) to their centroid, in their best-fit plane."""
    c = points - points.mean(axis=0)
    _, _, Vt = np.linalg.svd(c, full_matrices=False)
    flat = c @ Vt[:2].T
    r = np.linalg.norm(flat, axis=1)
    return float(r.min() / max(r.max(), 1e-300))
