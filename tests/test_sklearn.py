"""scikit-learn interplay: check_estimator, Pipeline, pickling, metric='precomputed'.

scikit-learn's common checks run on an instance sized for their tiny inputs
(n_components=1, k=4, K=5: some checks fit 10 points or 2 features).  The
checks listed in EXPECTED_FAILURES fit separated blobs (or iris, whose setosa
class is separated from the rest): the k-nearest-neighbour graph of such data
is disconnected, and SAKE refuses a disconnected proximity graph with a clear
error instead of embedding the pieces into one frame (docs/design.md: "a
disconnected graph is reported clearly, never silently embedded").  The
property each of them checks is tested below on connected data instead.
"""

import pickle

import numpy as np
import pytest
import scipy.sparse as sp
import sklearn
from sklearn.base import clone
from sklearn.model_selection import cross_val_score
from sklearn.neighbors import KNeighborsClassifier, NearestNeighbors, kneighbors_graph
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import StandardScaler

from sakecli import SAKE
from sakecli.core.quality import affine_error
from sakecli.data.generators import flat_patch, swiss_roll

_DISCONNECTED = ("fits separated blobs (or iris): the kNN graph is disconnected, which SAKE refuses "
                 "by design; tested on connected data in this module")
EXPECTED_FAILURES = {
    "check_positive_only_tag_during_fit": _DISCONNECTED,
    "check_pipeline_consistency": _DISCONNECTED,
    "check_estimators_pickle": _DISCONNECTED,
    "check_transformer_data_not_an_array": _DISCONNECTED,
    "check_transformer_general": _DISCONNECTED,
    "check_transformer_preserve_dtypes": _DISCONNECTED,
}
#: with metric='precomputed' the sparse checks pass random sparse matrices, which are not distance
#: graphs (they store zero distances between distinct points, refused as duplicate points)
EXPECTED_FAILURES_PRECOMPUTED = {
    **EXPECTED_FAILURES,
    "check_estimator_sparse_array": "random sparse input is not a distance graph (stored zeros = duplicates)",
    "check_estimator_sparse_matrix": "random sparse input is not a distance graph (stored zeros = duplicates)",
}

_SMALL = dict(n_components=1, n_neighbors=4, n_geodesic_neighbors=5)

if tuple(int(p) for p in sklearn.__version__.split(".")[:2]) >= (1, 6):
    from sklearn.utils.estimator_checks import parametrize_with_checks

    def _expected(estimator):
        return EXPECTED_FAILURES_PRECOMPUTED if estimator.metric == "precomputed" else EXPECTED_FAILURES

    @parametrize_with_checks([SAKE(**_SMALL), SAKE(**_SMALL, metric="precomputed")],
                             expected_failed_checks=_expected)
    def test_sklearn_common_checks(estimator, check):
        check(estimator)


@pytest.fixture(scope="module")
def roll():
    X, U = swiss_roll(800, seed=0)
    return X, U


def _small(**kw):
    return SAKE(n_neighbors=10, n_geodesic_neighbors=20, **kw)


def test_pipeline_with_a_classifier():
    # 800 training points: on 400 (half of the shared 800-point roll) the roll is too sparse for
    # (10, 20) and the embedding fails its self-check
    X, U = swiss_roll(1600, seed=0)
    y = (U[:, 0] > np.median(U[:, 0])).astype(int)  # the two halves of the unrolled sheet
    pipe = Pipeline([("sake", _small()), ("clf", KNeighborsClassifier(5))])
    scores = cross_val_score(pipe, X, y, cv=3)
    assert scores.min() >= 0.95
    pipe.fit(X[::2], y[::2])
    assert pipe.score(X[1::2], y[1::2]) >= 0.95
    # in R^3 the rolled halves interleave: the same classifier on raw X is worse at small k
    raw = Pipeline([("scale", StandardScaler()), ("clf", KNeighborsClassifier(5))]).fit(X[::2], y[::2])
    assert raw.score(X[1::2], y[1::2]) <= pipe.score(X[1::2], y[1::2])


def test_pipeline_consistency_and_fit_transform_equals_fit_then_transform(roll):
    X, _ = roll
    model = _small()
    Z1 = model.fit_transform(X)
    Z2 = clone(model).fit(X).transform(X)
    assert np.array_equal(Z1, Z2)
    pipe = Pipeline([("sake", _small())])
    assert np.array_equal(pipe.fit_transform(X), Z1)
    # list input (check_transformer_data_not_an_array), float32 input, negative coordinates
    assert np.allclose(_small().fit_transform(X.tolist()), Z1)
    Z32 = _small().fit_transform(X.astype(np.float32))
    assert Z32.dtype == np.float64 and affine_error(Z32, Z1) <= 1e-3
    assert np.allclose(_small().fit_transform(X - 100.0), Z1, atol=1e-8)


def test_pickle_round_trip(roll):
    X, _ = roll
    model = _small().fit(X)
    new, _ = swiss_roll(50, seed=9)
    back = pickle.loads(pickle.dumps(model))
    assert np.array_equal(back.embedding_, model.embedding_)
    assert np.array_equal(back.transform(new), model.transform(new))


def test_set_params_and_clone():
    model = SAKE(metric="precomputed", n_neighbors=7)
    assert clone(model).get_params() == model.get_params()
    assert model.set_params(metric="euclidean").metric == "euclidean"
    with pytest.raises(ValueError, match="metric"):
        SAKE(metric="cosine").fit(np.random.default_rng(0).uniform(size=(50, 3)))


def test_precomputed_matches_isomap_style_input():
    X, U = flat_patch(800, seed=3)
    A = kneighbors_graph(X, 10, mode="distance")
    sparse = SAKE(n_geodesic_neighbors=20, metric="precomputed").fit(A)
    assert sparse.embedding_.shape == (800, 2)
    # n_neighbors keeps the k shortest stored edges of each row
    A15 = kneighbors_graph(X, 15, mode="distance")
    trimmed = SAKE(n_neighbors=10, n_geodesic_neighbors=20, metric="precomputed").fit(A15)
    assert np.allclose(trimmed.embedding_, sparse.embedding_, atol=1e-8)
    # a dense distance matrix keeps the n_neighbors nearest of every row
    from scipy.spatial.distance import cdist

    dense = SAKE(n_neighbors=10, n_geodesic_neighbors=20, metric="precomputed").fit(cdist(X, X))
    assert np.allclose(dense.embedding_, sparse.embedding_, atol=1e-8)
    assert affine_error(sparse.embedding_, U) <= 0.15
    # new points: their distances to the training points, as a sparse row each
    new, Unew = flat_patch(40, seed=4)
    Znew = sparse.transform(NearestNeighbors(n_neighbors=10).fit(X).kneighbors_graph(new, mode="distance"))
    assert Znew.shape == (40, 2)
    Zd = dense.transform(cdist(new, X))
    assert np.allclose(Zd, Znew, atol=1e-8)


def test_precomputed_refuses_bad_graphs():
    X, _ = flat_patch(200, seed=5)
    A = kneighbors_graph(X, 8, mode="distance")
    A.data[A.indptr[3]] = 0.0  # an explicitly stored zero: two coincident points
    with pytest.raises(ValueError, match="zero distance"):
        SAKE(metric="precomputed").fit(A)
    two = sp.block_diag([kneighbors_graph(X, 8, mode="distance")] * 2, format="csr")
    with pytest.raises(ValueError, match="disconnected"):
        SAKE(metric="precomputed").fit(two)
    with pytest.raises(ValueError, match="fewer than n_neighbors"):
        SAKE(n_neighbors=9, metric="precomputed").fit(kneighbors_graph(X, 8, mode="distance"))
