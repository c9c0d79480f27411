"""scikit-learn estimator over the same numerical steps as the stages, without disk."""

import warnings

import numpy as np
import scipy.sparse as sp
from sklearn.base import BaseEstimator, TransformerMixin
from sklearn.neighbors import NearestNeighbors
from sklearn.utils.validation import check_array, check_is_fitted

from .core import embed as _embed
from .core import pipeline
from .core import precomputed as _precomputed
from .core import transform as _transform
from .core.graph import choose_knn_algorithm
from .errors import DataError, SakeWarning

try:  # scikit-learn >= 1.6
    from sklearn.utils.validation import validate_data as _validate_data
except ImportError:  # pragma: no cover
    def _validate_data(estimator, X, reset=True, **kwargs):
        return estimator._validate_data(X, reset=reset, **kwargs)

METRICS = ("euclidean", "precomputed")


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
    metric : {'euclidean', 'precomputed'}, default='euclidean'
        'precomputed': X is an (n_samples, n_samples) distance graph, sparse
        (stored entries are the edges, as from
        ``sklearn.neighbors.kneighbors_graph(X, mode='distance')``) or dense
        (a full distance matrix). With ``n_neighbors`` given (always for a
        dense matrix) only the k shortest edges of each row are kept. The
        local stage then knows only the graph's edge lengths: each
        neighborhood is unfolded by classical MDS of its shortest-path
        distances inside the neighborhood, without the geodesic curvature
        correction (which needs coordinates).  ``transform`` then takes an
        (n_queries, n_samples) matrix of distances to the training points.

    Attributes
    ----------
    embedding_ : (n_samples, n_components) array
    eigenvalues_ : (n_components,) array, the lowest non-constant eigenvalues of Q
    mds_residual_ : (n_samples,) array
    relative_position_error_ : (n_samples,) array
    distortion_ : (n_samples,) array, per-point distortion of the output against the local
        unfoldings (max |log| of the local map's singular values; 0 = isometric)
    check_ : dict, the self-check (``distortion``, ``folded``, ``foreign``, ``local_residual``,
        ``ambiguity``, ``failures``: a list of what failed, empty when it passed); a failure
        also raises a :class:`sakecli.errors.SakeWarning`
    spectral_gap_ : float, lambda_{d+1} / lambda_d of the normalized eigenproblem
    tried_neighbors_ : list of (k, K, failures), every (k, K) pair tried; when neither
        ``n_neighbors`` nor ``n_geodesic_neighbors`` is given and the self-check fails,
        the next candidate pair is tried (``sakecli.core.embed.neighbor_candidates``)
    n_features_in_ : int
    n_neighbors_, n_geodesic_neighbors_ : int, the resolved k and K
    fit_points_ : (n_distinct, n_features) array, the distinct training points
        (None with ``metric='precomputed'``), kept for ``transform``
    graph_ : (n_distinct, n_distinct) CSR proximity graph of the training points
    unique_rows_ : (n_distinct,) int array, the training row of each distinct point
    nbrs_ : NearestNeighbors on ``fit_points_`` (None with ``metric='precomputed'``)
    """

    def __init__(self, n_components=2, n_neighbors=None, n_geodesic_neighbors=None, geodesic_correction=True,
                 rescale=True, chunk_size=4096, random_state=0, tol=0.0, metric="euclidean"):
        self.n_components = n_components
        self.n_neighbors = n_neighbors
        self.n_geodesic_neighbors = n_geodesic_neighbors
        self.geodesic_correction = geodesic_correction
        self.rescale = rescale
        self.chunk_size = chunk_size
        self.random_state = random_state
        self.tol = tol
        self.metric = metric

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        if self.metric == "precomputed":
            tags.input_tags.pairwise = True
            tags.input_tags.sparse = True
        return tags

    def _resolved(self, X=None):
        d = int(self.n_components)
        if d < 1:
            raise ValueError(f"n_components must be a positive integer, got {self.n_components}")
        k, K = self.n_neighbors, self.n_geodesic_neighbors
        self.noise_level_ = None
        if X is not None:  # unset k / K follow the data's noise level, as in the graph stage
            k, K, self.noise_level_ = pipeline.resolve_neighbors(X, d, k, K)
        else:
            k0, K0 = pipeline.default_neighbors(d, noisy=False)
            k = int(k) if k is not None else k0
            K = int(K) if K is not None else K0 * k // k0
        if K <= d:
            raise ValueError(f"n_geodesic_neighbors must exceed n_components = {d}, got {K}")
        return d, k, K

    def fit(self, X, y=None):
        """Compute the embedding of X (n_samples, n_features), or of a distance graph with
        ``metric='precomputed'``."""
        if self.metric not in METRICS:
            raise ValueError(f"metric must be one of {', '.join(METRICS)}, got {self.metric!r}")
        if self.metric == "precomputed":
            return self._fit_precomputed(X)
        X = check_array(X, dtype=[np.float64, np.float32], ensure_min_samples=2)
        self.n_features_in_ = X.shape[1]
        d = self._resolved()[0]
        if X.shape[1] <= d:
            raise ValueError(f"n_components = {d} must be smaller than n_features = {X.shape[1]}: a "
                             f"{d}-dimensional embedding needs data of a higher dimension")
        seed = self._seed()
        try:
            out = _embed.embed_points(X, d, self.n_neighbors, self.n_geodesic_neighbors,
                                      correction=self.geodesic_correction, rescale=self.rescale,
                                      chunk_size=self.chunk_size, seed=int(seed), tol=float(self.tol))
        except DataError as exc:
            raise ValueError(str(exc)) from None
        g, loc, res, Xu, k, K = out["graph"], out["local"], out["solve"], out["points"], out["k"], out["K"]
        self.noise_level_ = out["noise"]
        self.tried_neighbors_ = out["tried"]
        inv = g["inverse"]
        self._record(res, loc, inv)
        # what transform needs: the distinct points, their graph and a search structure
        self.n_neighbors_, self.n_geodesic_neighbors_ = k, K
        self.fit_points_ = Xu
        self.graph_ = g["graph"]
        self.unique_rows_ = g["unique_rows"]
        self.nbrs_ = NearestNeighbors(algorithm=choose_knn_algorithm(Xu.shape[1])).fit(Xu)
        return self

    def _record(self, res, loc, inv):
        """Fitted attributes from a step_solve result; the self-check's failures as a SakeWarning."""
        self.embedding_ = res["Z"][inv]
        self.eigenvalues_ = res["eigenvalues"]
        self.mds_residual_ = loc["mds_residual"][inv]
        self.relative_position_error_ = res["relative_position_error"][inv]
        self.distortion_ = res["check"]["per_point_distortion"][inv]
        self.check_ = {key: value for key, value in res["check"].items() if key != "per_point_distortion"}
        self.spectral_gap_ = res["spectral_gap"]
        if self.check_["failures"]:
            warnings.warn("the embedding failed its self-check: " + "; ".join(self.check_["failures"]) +
                          ". Try other n_neighbors / n_geodesic_neighbors, or check n_components; "
                          "the figures are in check_ and distortion_", SakeWarning, stacklevel=3)

    def _local_options(self):
        """Keyword arguments of pipeline.step_local beyond (X, index, graph, d, correction, chunk_size),
        shared by fit and transform so new neighborhoods are unfolded like the training ones."""
        return {}

    def _seed(self):
        seed = 0 if self.random_state is None else self.random_state
        if not isinstance(seed, (int, np.integer)):
            raise ValueError("random_state must be an integer seed (the output is deterministic)")
        return int(seed)

    def _fit_precomputed(self, X):
        if sp.issparse(X):
            X = check_array(X, accept_sparse="csr", dtype=[np.float64, np.float32], ensure_min_samples=2)
            user_k = self.n_neighbors
        else:
            X = check_array(X, dtype=[np.float64, np.float32], ensure_min_samples=2)
            user_k = self._resolved()[1]  # a dense matrix stores every pair: keep the k nearest
            X = sp.csr_matrix(np.where(np.eye(*X.shape, dtype=bool), 0.0, X))
        self.n_features_in_ = X.shape[1]
        d, k, K = self._resolved()
        try:
            G = _precomputed.distance_graph(X, user_k)
            count, _, sizes = pipeline._graph.components(G)
            if count > 1:
                raise DataError(f"the precomputed distance graph is disconnected: "
                                f"{pipeline._graph.describe_components(sizes)}; store more neighbours")
            nb = pipeline.step_neighborhoods(G, K)
            loc = _precomputed.step_local_precomputed(nb["index"], G, d, self.chunk_size)
            Q = pipeline.step_assemble(nb["index"], loc["basis"])
            # the paper's d lowest modes, scaled on the exact edge lengths (core/precomputed.py)
            res = pipeline.step_solve(Q, nb["index"], loc["Y"], loc["basis"], d, self.rescale, self._seed(),
                                      float(self.tol), modes=d, edges=_precomputed.regular_edges(G),
                                      mds_residual=loc["mds_residual"])
        except DataError as exc:
            raise ValueError(str(exc)) from None
        self._record(res, loc, np.arange(G.shape[0]))
        self.n_neighbors_ = int(np.diff(G.indptr).min()) if user_k is None else int(user_k)
        self.n_geodesic_neighbors_ = K
        self.fit_points_ = None
        self.graph_ = G
        self.unique_rows_ = np.arange(G.shape[0], dtype=np.int64)
        self.nbrs_ = None
        return self

    def fit_transform(self, X, y=None):
        """Fit and return the embedding (n_samples, n_components)."""
        return self.fit(X).embedding_

    def transform(self, X):
        """Place new points into the fitted embedding without refitting.

        Each new point is joined to its k nearest training points, gets its
        geodesic K-neighborhood through the training graph, has that
        neighborhood unfolded as in the fit (§2.3), and is placed by the
        least-squares affine map from its neighbours' local coordinates to
        their fitted coordinates (:mod:`sakecli.core.transform`).  A point equal
        to a training point gets that point's coordinate.

        Parameters
        ----------
        X : (n_queries, n_features) array, or with ``metric='precomputed'`` an
            (n_queries, n_samples_fit) matrix of distances to the training points
            (sparse: the stored entries are the new point's edges)

        Returns
        -------
        (n_queries, n_components) array
        """
        check_is_fitted(self, "embedding_")
        d = int(self.n_components)
        Z = self.embedding_[self.unique_rows_]
        if self.metric == "precomputed":
            X = _validate_data(self, X, reset=False, accept_sparse="csr", dtype=[np.float64, np.float32])
            if not sp.issparse(X):
                X = np.asarray(X, np.float64)
                near = np.argsort(X, axis=1, kind="stable")[:, :self.n_neighbors_]
                X = sp.csr_matrix((np.take_along_axis(X, near, 1).ravel(),
                                   (np.repeat(np.arange(X.shape[0]), near.shape[1]), near.ravel())),
                                  shape=X.shape)
            seeds, dists = _transform.sparse_row_seeds(X, self.n_neighbors)
            out = []
            for start in range(0, seeds.shape[0], self.chunk_size):
                stop = start + self.chunk_size
                out.append(_transform.transform_chunk_precomputed(
                    seeds[start:stop], dists[start:stop], self.graph_, Z, self.n_geodesic_neighbors_, d)["Z"])
            return np.concatenate(out) if out else np.empty((0, Z.shape[1]))
        X = _validate_data(self, X, reset=False, dtype=[np.float64, np.float32])
        res = _transform.transform_points(X, self.fit_points_, self.graph_, Z, self.nbrs_, self.n_neighbors_,
                                          self.n_geodesic_neighbors_, d, self.geodesic_correction,
                                          self.chunk_size, local_options=self._local_options())
        return res["Z"]
