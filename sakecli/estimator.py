"""scikit-learn estimator over the same numerical steps as the stages, without disk."""

import numpy as np
from sklearn.base import BaseEstimator, TransformerMixin
from sklearn.utils.validation import check_array

from .config import default_K, default_k
from .core import pipeline
from .errors import DataError


class SAKE(TransformerMixin, BaseEstimator):
    """Spectral Affine-Kernel Embedding (Budninskiy, Liu, Tong, Desbrun).

    Parameters
    ----------
    n_components : int, default=2
        Target dimension d.
    n_neighbors : int, optional
        Proximity-graph valence k (default ``max(8, 4 * n_components)``).
    n_geodesic_neighbors : int, optional
        Geodesic neighborhood size K (default ``2 * n_neighbors``).
    geodesic_correction : bool, default=True
        Geodesic curvature correction of the local distances (paper §2.3).
    rescale : bool, default=True
        Metric rescale: output coordinates with true lengths.
    chunk_size : int, default=4096
        Neighborhoods processed per batch.
    random_state : int, default=0
        Seed of the eigensolver start vector.
    tol : float, default=0.0
        Eigensolver tolerance (0 = machine precision).

    Attributes
    ----------
    embedding_ : (n_samples, n_components) array
    eigenvalues_ : (n_components,) array, the lowest non-constant eigenvalues of Q
    mds_residual_ : (n_samples,) array
    relative_position_error_ : (n_samples,) array
    n_features_in_ : int
    """

    def __init__(self, n_components=2, n_neighbors=None, n_geodesic_neighbors=None, geodesic_correction=True,
                 rescale=True, chunk_size=4096, random_state=0, tol=0.0):
        self.n_components = n_components
        self.n_neighbors = n_neighbors
        self.n_geodesic_neighbors = n_geodesic_neighbors
        self.geodesic_correction = geodesic_correction
        self.rescale = rescale
        self.chunk_size = chunk_size
        self.random_state = random_state
        self.tol = tol

    def _resolved(self):
        d = int(self.n_components)
        if d < 1:
            raise ValueError(f"n_components must be a positive integer, got {self.n_components}")
        k = int(self.n_neighbors) if self.n_neighbors is not None else default_k(d)
        K = int(self.n_geodesic_neighbors) if self.n_geodesic_neighbors is not None else default_K(k, d)
        if K <= d:
            raise ValueError(f"n_geodesic_neighbors must exceed n_components = {d}, got {K}")
        return d, k, K

    def fit(self, X, y=None):
        """Compute the embedding of X (n_samples, n_features)."""
        X = check_array(X, dtype=[np.float64, np.float32], ensure_min_samples=2)
        self.n_features_in_ = X.shape[1]
        d, k, K = self._resolved()
        seed = 0 if self.random_state is None else self.random_state
        if not isinstance(seed, (int, np.integer)):
            raise ValueError("random_state must be an integer seed (the output is deterministic)")
        try:
            g = pipeline.step_graph(X, k)
            nb = pipeline.step_neighborhoods(g["graph"], K)
            Xu = X[g["unique_rows"]]
            loc = pipeline.step_local(Xu, nb["index"], g["graph"], d, self.geodesic_correction, self.chunk_size)
            Q = pipeline.step_assemble(nb["index"], loc["basis"])
            res = pipeline.step_solve(Q, nb["index"], loc["Y"], loc["basis"], d, self.rescale, int(seed),
                                      float(self.tol))
        except DataError as exc:
            raise ValueError(str(exc)) from None
        inv = g["inverse"]
        self.embedding_ = res["Z"][inv]
        self.eigenvalues_ = res["eigenvalues"]
        self.mds_residual_ = loc["mds_residual"][inv]
        self.relative_position_error_ = res["relative_position_error"][inv]
        return self

    def fit_transform(self, X, y=None):
        """Fit and return the embedding (n_samples, n_components)."""
        return self.fit(X).embedding_
