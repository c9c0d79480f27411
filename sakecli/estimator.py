"""scikit-learn estimator over the same numerical steps as the stages, without disk."""

import contextlib
import sys
import warnings

import numpy as np
import scipy.sparse as sp
from sklearn.base import BaseEstimator, ClassNamePrefixFeaturesOutMixin, TransformerMixin, _fit_context
from sklearn.neighbors import NearestNeighbors
from sklearn.utils.validation import check_is_fitted

from . import params as _params
from .core import embed as _embed
from .core import policy, steps
from .core import precomputed as _precomputed
from .core import transform as _transform
from .core.graph import choose_knn_algorithm, merge_duplicates
from .core.kernels.jit import announce_first_compile
from .errors import DataError, SakeError, SakeWarning

try:  # scikit-learn >= 1.6
    from sklearn.utils.validation import validate_data as _validate_data
except ImportError:  # pragma: no cover

    def _validate_data(estimator, X, reset=True, **kwargs):
        return estimator._validate_data(X, reset=reset, **kwargs)


METRICS = _params.METRICS
#: sparse input with coordinates is densified up to this many bytes (the local stage needs Gram blocks)
SPARSE_DENSE_MAX_BYTES = policy.GLOBAL_GRAM_MAX_BYTES


@contextlib.contextmanager
def _estimator_errors():
    """Core errors re-raised as ValueError / RuntimeError, worded with the estimator's parameter names."""
    try:
        yield
    except SakeError as exc:
        template = getattr(exc, "template", str(exc))
        kind = ValueError if isinstance(exc, (DataError, ValueError)) else RuntimeError
        raise kind(_params.estimator_wording(template)) from None


def _warn(template):
    """A SakeWarning in the estimator's names, attributed to the caller's line (outside sakecli and sklearn)."""
    frame, level = sys._getframe(1), 2
    while frame is not None and frame.f_globals.get("__name__", "").startswith(("sakecli.", "sklearn.")):
        frame, level = frame.f_back, level + 1
    warnings.warn(_params.estimator_wording(template), SakeWarning, stacklevel=level)


class SAKE(ClassNamePrefixFeaturesOutMixin, TransformerMixin, BaseEstimator):
    """Spectral Affine-Kernel Embedding (Budninskiy, Liu, Tong, Desbrun).

    Parameters
    ----------
    n_components : int, default=2
        Target dimension d, at most the number of features (data with d
        features embeds as itself, up to a rigid motion).
    n_neighbors : int, optional
        Proximity-graph valence k.  Default: from the data's noise level,
        ``max(8, 4 * n_components)`` on clean data and on noisy data projected
        onto their manifold (``denoise``), ``max(15, 4 * n_components)`` on
        noisy data embedded as given (see ``noise_level_``), at most n_distinct - 2.
    n_geodesic_neighbors : int, optional
        Geodesic neighborhood size K.  Default: ``2 * n_neighbors`` on clean
        data, ``5 * n_neighbors`` on noisy data, at most n_distinct - 1;
        at least ``n_components + 2``.
    geodesic_correction : bool, default=True
        Geodesic curvature correction of the local distances (paper §2.3).
    rescale : bool, default=True
        Metric rescale: output coordinates with true lengths.
    chunk_size : int, default=4096
        Neighborhoods processed per batch (memory bound; no effect on the result).
    random_state : int or None, default=0
        Seed of the eigensolver start vector, 0 to 2**32 - 1 (None: 0; the output is deterministic).
    tol : float, default=0.0
        Eigensolver tolerance (0 = machine precision).
    metric : {'euclidean', 'precomputed'}, default='euclidean'
        'precomputed': X is an (n_samples, n_samples) distance graph, sparse
        (stored entries are the edges, as from
        ``sklearn.neighbors.kneighbors_graph(X, mode='distance')``) or dense
        (a full distance matrix). With ``n_neighbors`` given (always for a
        dense matrix) only the k shortest edges of each row are kept; a
        stored zero off the diagonal merges two points into one. The
        local stage then knows only the graph's edge lengths: each
        neighborhood is unfolded by classical MDS of its shortest-path
        distances inside the neighborhood, without the geodesic curvature
        correction (which needs coordinates); a :class:`~sakecli.errors.SakeWarning`
        says when the result folds the graph.  ``transform`` then takes an
        (n_queries, n_samples) matrix of distances to the training points.
    smooth : bool, default=False
        Fit the normal offsets used by the correction with a quadratic (noisy data).
    modes : int, optional
        Eigenvectors searched for the embedding subspace (default
        ``n_components + 2``; ``n_components`` with 'precomputed'), from
        ``n_components`` to 200 and fewer than the distinct samples.
    components : {'each', 'refuse'}, default='each'
        A disconnected proximity graph: 'each' embeds every connected
        component on its own, at its own scale, lays them out side by side
        along the first axis without overlap (each within a tenth of its extent
        of the next) and raises a :class:`~sakecli.errors.SakeWarning` with
        their sizes; 'refuse' raises a ValueError.  A component with fewer
        points than ``n_geodesic_neighbors`` + 1 gives each of its points the
        whole component as neighborhood (with a warning).
    neighbors_algorithm : {'auto', 'kd_tree', 'ball_tree', 'brute'}, default='auto'
        Nearest-neighbour search (no effect on the result: ties are broken by index).
    landmarks : 'auto', 'none' or int, default='auto'
        Landmark mode (:mod:`sakecli.core.landmarks`): an integer N embeds N
        well-spread samples with the full solve, then places every sample from
        them as ``transform`` places new points; 'none' is the full solve on
        all samples; 'auto' is landmark mode from 50,000 samples on
        (a fifth of them as landmarks, 10,000 to 50,000; for
        ``n_components`` >= 3 from 200,000 samples, 50,000 landmarks) and the
        full solve below (``sakecli.core.landmarks.auto_landmarks``, measured
        there).  In landmark mode the self-check (``check_``,
        ``eigenvalues_``, ``spectral_gap_``, the warnings) is that of the
        landmark solve; ``distortion_`` and ``relative_position_error_`` are
        NaN for the samples that are not landmarks, and ``mds_residual_`` is
        that of each sample's placement.  Not with 'precomputed'.
    denoise : {'auto', 'none'}, default='auto'
        With 'auto', noisy samples (``noise_level_``) are projected onto their
        manifold by a moving-least-squares fit before any length is measured
        (:mod:`sakecli.core.denoise`; patch radius from the sample spacing and
        the measured curvature), and the projection is embedded with the
        clean defaults of k and K; the samples themselves are not changed.
        Not for the huge-D path of one global Gram matrix (image collections),
        ``n_components`` >= 3 or 'precomputed' (``sakecli.core.policy.denoises``).  'none' embeds noisy samples as given, with the
        noisy defaults.
    outliers : {'place', 'nan', 'keep'}, default='place'
        Samples that lie off the manifold (background clutter, far-moved
        samples; :mod:`sakecli.core.outliers`) are found from the data, left
        out of the graph, the local unfoldings and the solve, and reported in
        ``outliers_``.  'place': their rows of the embedding are placed by the
        out-of-sample map of ``transform``, each projected onto the fitted
        points' manifold first (``transform`` of the same rows projects them
        only where the fit was projected, so it may differ); 'nan': their rows
        are NaN; 'keep': they are not looked for.  Nothing is flagged on clean
        or Gaussian-noisy samples of a manifold (the fit is then the same,
        bit for bit, as with 'keep'), below 250 distinct samples (d = 2), with
        'precomputed' or on the huge-D path of one global Gram matrix (image
        collections), or in landmark mode.

    Attributes
    ----------
    embedding_ : ndarray of shape (n_samples, n_components)
    eigenvalues_ : ndarray of shape (n_modes,)
        The lowest non-constant eigenvalues of Q searched for the embedding
        (of the largest component): n_modes = ``modes``, by default
        n_components + 2 with coordinates and n_components with 'precomputed'
        (fewer when the data have fewer points).
    noise_level_ : float or None
        90th percentile of the fraction of each kNN patch's variance off a quadratic graph
        over its top n_components PCA plane; above
        ``sakecli.core.policy.NOISE_THRESHOLD`` the data count as noisy,
        which sets the default k and K.  None with 'precomputed'.
    noise_sigma_ : float
        The normal noise sigma measured for the projection (``denoise``),
        NaN when the samples were not projected.
    denoise_patch_ : int
        Samples per patch of the projection, 0 when they were not projected.
    placement_patch_ : int
        Fitted samples per patch that ``transform`` (and the landmark
        placement) projects new points onto first, 0 when it does not
        (``sakecli.core.denoise.placement_patch``).
    selection_ambiguity_ : float
        mu_{d+1} / mu_d of the selection metric (near 0 when exactly d
        directions carry length; 0 when the first d modes were kept); a
        large value fails the self-check.
    distortion_ : ndarray of shape (n_samples,)
        Per-point distortion of the output against the local unfoldings
        (max |log| of the local map's singular values; 0 = isometric).
    check_ : dict
        The self-check (``distortion``, ``folded``, ``foreign``,
        ``local_residual``, ``ambiguity``, ``failures``: a list of what failed,
        empty when it passed); a failure also raises a
        :class:`~sakecli.errors.SakeWarning`.
    spectral_gap_ : float
        lambda_{d+1} / lambda_d of the normalized eigenproblem (of the largest component).
    tried_neighbors_ : list of (k, K, failures)
        Every (k, K) pair tried; when neither ``n_neighbors`` nor
        ``n_geodesic_neighbors`` is given and the self-check fails, the next
        candidate pair is tried (``sakecli.core.embed.neighbor_candidates``).
    component_sizes_ : ndarray of shape (n_graph_components,)
        Sizes of the proximity graph's connected components, largest first.
    component_labels_ : ndarray of shape (n_samples,)
        The component of each sample (0 = the largest).
    mds_residual_ : ndarray of shape (n_samples,)
    relative_position_error_ : ndarray of shape (n_samples,)
    edge_stretch_ : float, only with 'precomputed'
        Median relative error of the embedded edge lengths against the given
        distances; above 0.12 a SakeWarning says the output folds the graph.
        Where even the best start leaves the local unfoldings misfit, the
        self-check reports the graph too sparse to tell (a SakeWarning that
        asks for more stored neighbours; ``core/precomputed.py``).
    n_features_in_ : int
    feature_names_in_ : ndarray of shape (n_features_in_,), when X has string column names
    n_neighbors_, n_geodesic_neighbors_ : int, the resolved k and K
    fit_points_ : ndarray of shape (n_distinct, n_features) or None
        The distinct training points (None with 'precomputed'), kept for ``transform``.
    graph_ : sparse matrix of shape (n_distinct, n_distinct)
        CSR proximity graph of the distinct training points.
    unique_rows_ : ndarray of shape (n_distinct,)
        The training row of each distinct point.
    nbrs_ : NearestNeighbors on ``fit_points_`` (None with 'precomputed')
    landmark_rows_ : ndarray of shape (n_landmarks,) or None
        The training rows embedded by the landmark solve (None for the full solve).
    outliers_ : ndarray of shape (n_samples,), bool
        The samples found to lie off the manifold and left out of the fit (``outliers``); their
        ``component_labels_`` are -1, their ``distortion_`` and ``relative_position_error_`` NaN.
    """

    _parameter_constraints = _params.parameter_constraints()

    def __init__(
        self,
        *,
        n_components=2,
        n_neighbors=None,
        n_geodesic_neighbors=None,
        geodesic_correction=True,
        rescale=True,
        chunk_size=4096,
        random_state=0,
        tol=0.0,
        metric="euclidean",
        smooth=False,
        modes=None,
        components="each",
        neighbors_algorithm="auto",
        landmarks="auto",
        denoise="auto",
        outliers="place",
    ):
        self.n_components = n_components
        self.n_neighbors = n_neighbors
        self.n_geodesic_neighbors = n_geodesic_neighbors
        self.geodesic_correction = geodesic_correction
        self.rescale = rescale
        self.chunk_size = chunk_size
        self.random_state = random_state
        self.tol = tol
        self.metric = metric
        self.smooth = smooth
        self.denoise = denoise
        self.outliers = outliers
        self.modes = modes
        self.components = components
        self.neighbors_algorithm = neighbors_algorithm
        self.landmarks = landmarks

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.input_tags.sparse = True
        if self.metric == "precomputed":
            tags.input_tags.pairwise = True
            tags.input_tags.positive_only = True  # distances
        return tags

    def _settings(self):
        """{config key: value} of the parameters (for :func:`sakecli.params.check_settings`)."""
        return {p.key: getattr(self, p.name) for p in _params.PARAMS if p.key is not None and p.name is not None}

    @_fit_context(prefer_skip_nested_validation=True)
    def fit(self, X, y=None):
        """Compute the embedding of X (n_samples, n_features), or of a distance graph with
        ``metric='precomputed'``.

        Parameters
        ----------
        X : array-like or sparse matrix of shape (n_samples, n_features), or
            (n_samples, n_samples) distances with ``metric='precomputed'``
        y : ignored

        Returns
        -------
        self
        """
        with _estimator_errors():  # the rules between parameters, shared with the config (sakecli/params.py)
            _params.check_settings(self._settings())
        announce_first_compile()  # one line on stderr if this process compiles a kernel (a cold numba cache)
        with _estimator_errors():
            self._fit(X)
        self._n_features_out = self.n_components
        return self

    def _dense_points(self, X):
        """Sparse coordinates as a dense array (the local stage needs Gram blocks of the points)."""
        if not sp.issparse(X):
            return X
        if X.shape[0] * X.shape[1] * X.dtype.itemsize > SPARSE_DENSE_MAX_BYTES:
            raise ValueError(
                f"sparse input of shape {X.shape} is too large to densify for the local fits "
                f"({SPARSE_DENSE_MAX_BYTES >> 20} MiB at most); reduce its dimension first, e.g. "
                f"with sklearn.decomposition.TruncatedSVD"
            )
        return X.toarray()

    def _fit(self, X):
        X = _validate_data(self, X, accept_sparse="csr", dtype=[np.float64, np.float32], ensure_min_samples=2)
        precomputed = self.metric == "precomputed"
        if not precomputed:  # (a distance graph's distinct rows are counted by its graph step)
            X = self._dense_points(X)
            _params.check_settings(self._settings(), n=merge_duplicates(X)[0].size, D=X.shape[1])
        emb = _embed.embed_points(X, self._options())  # the chain and its policy (core/embed.py)
        g, nb, sol = emb.graph, emb.neighborhoods, emb.solve
        self.noise_level_ = None if precomputed else float(g.noise_level)
        self.noise_sigma_, self.denoise_patch_ = float(g.noise_sigma), int(g.denoise_patch)
        self.placement_patch_ = int(g.placement_patch)
        self.tried_neighbors_ = emb.tried
        self._report_components(emb.k, g.component_sizes)
        self._report_small(nb.index, g.labels, emb.K)
        check = {
            "distortion": sol.check_distortion,
            "folded": sol.check_folded,
            "foreign": sol.check_foreign,
            "local_residual": sol.check_local_residual,
            "ambiguity": float(sol.selection_ambiguity),
            "failures": list(sol.check_failures),
        }
        # landmark mode: a placed row is in the component of its nearest landmark; an outlier in none (-1)
        if emb.landmark_rows is not None:
            labels = g.labels[sol.nearest_landmark]
        else:
            labels = np.where(g.inverse >= 0, g.labels[g.inverse], -1)
        self.outliers_ = np.zeros(X.shape[0], bool)
        if g.has("outlier"):
            self.outliers_[g.landmark_rows if emb.landmark_rows is not None else slice(None)] = g.outlier > 0
        self._store(
            sol.Z,
            sol.eigenvalues,
            check,
            sol.spectral_gap,
            sol.mds_residual,
            sol.relative_position_error,
            sol.distortion,
            g.proximity_graph,
            g.unique_rows,
            g.component_sizes,
            labels,
        )
        self.landmark_rows_ = emb.landmark_rows
        self.n_neighbors_, self.n_geodesic_neighbors_ = emb.k, emb.K
        if precomputed:
            self._fit_graph_only(g, sol)
            return
        self.fit_points_ = g.points(X)
        self._principal = (g.principal_mean, g.principal_basis) if g.has("principal_basis") else None
        self.nbrs_ = NearestNeighbors(algorithm=choose_knn_algorithm(X.shape[1], self.neighbors_algorithm)).fit(
            self.fit_points_
        )
        # landmark fits and projected points are not the training rows: transform gives a training row its
        # fitted coordinate by equality (core/transform.py)
        self._known_rows = X if emb.landmark_rows is not None or g.has("denoised") else None

    def _fit_graph_only(self, g, sol):
        """What a fit of a distance graph has instead of points: how far it stretches the graph's edges."""
        self._distinct_of_row = g.inverse
        self.edge_stretch_ = float(sol.edge_stretch)
        folded = policy.folded_graph_warning(self.edge_stretch_)
        if folded:
            _warn(folded)
        self.fit_points_ = None
        self.nbrs_ = None
        self._known_rows, self._principal = None, None

    def _options(self):
        """The :class:`sakecli.params.EmbedOptions` of the parameters."""
        values = {key: value for key, value in self._settings().items() if key in _params.OPTION_KEYS}
        values.update({"solve.seed": self._seed(), "solve.tol": float(self.tol)})
        return _params.EmbedOptions.from_values(values)

    def _store(
        self,
        Z,
        eigenvalues,
        check,
        spectral_gap,
        mds_residual,
        relative_position_error,
        distortion,
        graph,
        unique_rows,
        sizes,
        labels,
    ):
        """The fitted attributes common to both metrics (one row per sample); the self-check's failures as a
        SakeWarning."""
        self.embedding_ = Z
        self.eigenvalues_ = eigenvalues
        self.selection_ambiguity_ = float(check["ambiguity"])
        self.mds_residual_ = mds_residual
        self.relative_position_error_ = relative_position_error
        self.distortion_ = distortion
        self.check_ = check
        self.spectral_gap_ = spectral_gap
        self.graph_ = graph
        self.unique_rows_ = unique_rows
        self.component_sizes_ = np.asarray(sizes, np.int64)
        self.component_labels_ = labels
        if self.check_["failures"]:
            _warn(
                "the embedding failed its self-check: "
                + "; ".join(self.check_["failures"])
                + ". Try other n_neighbors / n_geodesic_neighbors, or check n_components; "
                "the figures are in check_ and distortion_"
            )

    def _report_components(self, k, sizes):
        if len(sizes) > 1:
            _warn(policy.disconnected_warning(k, sizes))

    def _report_small(self, index, labels, K):
        small = steps.small_components(index, labels, K)
        if small:
            _warn(policy.small_components_warning(small, K))

    def _seed(self):
        return 0 if self.random_state is None else int(self.random_state)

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
        with _estimator_errors():
            if self.metric == "precomputed":
                return self._transform_precomputed(X)
            X = self._dense_points(
                _validate_data(self, X, reset=False, accept_sparse="csr", dtype=[np.float64, np.float32])
            )
            res = _transform.transform_points(
                X,
                self.fit_points_,
                self.graph_,
                self.embedding_[self.unique_rows_],
                self.nbrs_,
                self.n_neighbors_,
                self.n_geodesic_neighbors_,
                self.n_components,
                self.geodesic_correction,
                self.chunk_size,
                smooth=self.smooth,
                patch=self.placement_patch_,
                known=self._known(),
                principal=self._principal,
            )
        return res["Z"]

    def _known(self):
        """(training rows, their coordinates) for ``transform`` where the fit's points are not the rows
        themselves (a landmark fit, projected points); None otherwise."""
        return None if self._known_rows is None else (self._known_rows, self.embedding_)

    def _transform_precomputed(self, X):
        X = _validate_data(self, X, reset=False, accept_sparse="csr", dtype=[np.float64, np.float32])
        if not sp.issparse(X):
            X = np.asarray(X, np.float64)
            near = np.argsort(X, axis=1, kind="stable")[:, : self.n_neighbors_]
            X = sp.csr_matrix(
                (
                    np.take_along_axis(X, near, 1).ravel(),
                    (np.repeat(np.arange(X.shape[0]), near.shape[1]), near.ravel()),
                ),
                shape=X.shape,
            )
        X = _precomputed.merged_queries(X, self._distinct_of_row, self.unique_rows_.size)
        seeds, dists = _transform.sparse_row_seeds(X, self.n_neighbors)
        Z = self.embedding_[self.unique_rows_]
        out = []
        for start in range(0, seeds.shape[0], self.chunk_size):
            stop = start + self.chunk_size
            out.append(
                _transform.transform_chunk_precomputed(
                    seeds[start:stop], dists[start:stop], self.graph_, Z, self.n_geodesic_neighbors_, self.n_components
                )["Z"]
            )
        return np.concatenate(out) if out else np.empty((0, Z.shape[1]))


def estimate_dimension(X, *, max_dim=None, **params):
    """The intrinsic dimension of the points X, with the evidence.

    Three estimates and a vote (:func:`sakecli.core.dimension.estimate_dimension`): Levina-Bickel's
    maximum likelihood, local PCA, and the test on Q, which embeds X in each candidate dimension as
    ``SAKE(**params)`` would (``n_neighbors`` left None: 8, ``n_geodesic_neighbors``: twice that) and
    judges how well the result keeps the local unfoldings.  ``sake dimension CONFIG`` is the same on a
    config's data.

    Parameters
    ----------
    X : array-like of shape (n_samples, n_features)
    max_dim : int, optional, the largest dimension considered (default min(n_features, 6))
    **params : the parameters of :class:`SAKE` (``n_components`` is not used)

    Returns
    -------
    dict with ``estimate`` (int) and the evidence: ``mle``, ``pca``, ``q`` (None when the test was
    skipped, ``q_note`` says why), ``q_candidates``, ``q_errors``, ``q_eigenvalues``, ``pca_cumulative``, ...
    """
    from .core.dimension import estimate_dimension as _estimate

    if max_dim is not None and (not isinstance(max_dim, (int, np.integer)) or max_dim < 1):
        raise ValueError(f"max_dim must be a positive integer, got {max_dim!r}")
    est = SAKE(**params)
    est._validate_params()  # each parameter's range, as fit checks it
    with _estimator_errors():
        _params.check_settings(est._settings())
    X = np.asarray(_validate_data(est, X, dtype=np.float64, ensure_min_samples=2))
    with _estimator_errors():
        return _estimate(X, est._options(), max_dim=max_dim)
