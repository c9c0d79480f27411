"""Peer methods (scikit-learn's sklearn.manifold) run on the same data as SAKE, for benchmarks and figures."""

import time

import numpy as np

#: the scikit-learn methods the paper compares with
PEERS = ("Isomap", "LLE", "MLLE", "HLLE", "LTSA", "SpectralEmbedding")


def run_peer(name, X, d, k, seed=0):
    """Embed X with a scikit-learn method.

    Parameters
    ----------
    name : one of PEERS
    X : (n, D)
    d : int
    k : int, number of neighbours

    Returns
    -------
    Z : (n, d) or None when the method fails; seconds : float
    """
    from sklearn import manifold

    if name == "Isomap":
        model = manifold.Isomap(n_neighbors=k, n_components=d)
    elif name == "SpectralEmbedding":
        model = manifold.SpectralEmbedding(n_components=d, n_neighbors=k, random_state=seed)
    else:
        method = {"LLE": "standard", "MLLE": "modified", "HLLE": "hessian", "LTSA": "ltsa"}[name]
        if method == "hessian":
            k = max(k, d * (d + 3) // 2 + 1)
        model = manifold.LocallyLinearEmbedding(
            n_neighbors=k,
            n_components=d,
            method=method,
            eigen_solver="dense" if X.shape[0] <= 1000 else "arpack",
            random_state=seed,
        )
    start = time.perf_counter()
    try:
        Z = model.fit_transform(X)
    except Exception:  # a peer that fails (singular matrices, no convergence) is reported as failed
        return None, time.perf_counter() - start
    if not np.all(np.isfinite(Z)):
        return None, time.perf_counter() - start
    return Z, time.perf_counter() - start


def run_sake(X, d, k=None, K=None, **kw):
    """Embed X with SAKE; returns (Z, seconds)."""
    from sakecli.estimator import SAKE

    start = time.perf_counter()
    Z = SAKE(n_components=d, n_neighbors=k, n_geodesic_neighbors=K, **kw).fit_transform(X)
    return Z, time.perf_counter() - start
