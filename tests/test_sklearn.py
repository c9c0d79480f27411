"""scikit-learn interplay: check_estimator, scikit-learn's manifold tests, parameters, metric='precomputed'.

scikit-learn's common checks run on the default instances, with no expected
failures: tiny inputs get the neighbourhoods they can support, and separated
blobs are embedded component by component (with a SakeWarning).
"""

import pickle
import re
import warnings

import numpy as np
import pytest
import scipy.sparse as sp
import sklearn
from sklearn.base import clone
from sklearn.compose import ColumnTransformer
from sklearn.datasets import load_digits, make_blobs, make_s_curve
from sklearn.manifold import Isomap
from sklearn.model_selection import cross_val_score
from sklearn.neighbors import KNeighborsClassifier, NearestNeighbors, kneighbors_graph
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import StandardScaler

from sakecli import SAKE
from sakecli.core.quality import affine_error, rigid_error
from sakecli.data.generators import flat_patch, random_rotation, swiss_roll
from sakecli.errors import SakeWarning
from sakecli.params import BY_KEY, PARAMS

if tuple(int(p) for p in sklearn.__version__.split(".")[:2]) >= (1, 6):
    from sklearn.utils.estimator_checks import parametrize_with_checks

    @pytest.mark.filterwarnings("ignore::sakecli.errors.SakeWarning")
    @parametrize_with_checks([SAKE(), SAKE(metric="precomputed")])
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
    # new points: on the training patch's plane (flat_patch(seed=3) rotates by random_rotation(3, 4))
    Unew = np.random.default_rng(4).uniform(0.0, 1.0, (40, 2))
    new = Unew @ random_rotation(3, 4)[:, :2].T
    assert np.allclose(X, U @ random_rotation(3, 4)[:, :2].T)
    Znew = sparse.transform(NearestNeighbors(n_neighbors=10).fit(X).kneighbors_graph(new, mode="distance"))
    assert Znew.shape == (40, 2)
    # placed in the training frame: one affine map takes the truth of old and new points to their coordinates
    assert affine_error(np.vstack([sparse.embedding_, Znew]), np.vstack([U, Unew])) <= 0.15
    Zd = dense.transform(cdist(new, X))
    assert np.allclose(Zd, Znew, atol=1e-8)


def test_precomputed_merges_zeros_and_embeds_pieces():
    X, _ = flat_patch(200, seed=5)
    A = kneighbors_graph(X, 8, mode="distance").tocoo()
    # an explicitly stored zero: points 3 and 7 coincide and share a coordinate
    A = sp.csr_matrix((np.r_[A.data, 0.0], (np.r_[A.row, 3], np.r_[A.col, 7])), shape=A.shape)
    assert A[3, 7] == 0 and A.nnz == 200 * 8 + 1
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SakeWarning)
        Z = SAKE(metric="precomputed").fit_transform(A)
    assert np.array_equal(Z[3], Z[7]) and not np.array_equal(Z[3], Z[4])
    two = sp.block_diag([kneighbors_graph(X, 8, mode="distance")] * 2, format="csr")
    with pytest.warns(SakeWarning, match="2 components of sizes 200, 200"):
        SAKE(metric="precomputed").fit(two)
    with pytest.raises(ValueError, match="disconnected"):
        SAKE(metric="precomputed", components="refuse").fit(two)
    with pytest.raises(ValueError, match="fewer than n_neighbors"):
        SAKE(n_neighbors=9, metric="precomputed").fit(kneighbors_graph(X, 8, mode="distance"))
    with pytest.raises(ValueError, match="Negative values"):
        SAKE(metric="precomputed").fit(-kneighbors_graph(X, 8, mode="distance"))


# --- scikit-learn's method-agnostic manifold tests (sklearn/manifold/tests), ported to SAKE ------------


def test_manifold_transform_of_noisy_points_stays_close():
    # test_isomap.py::test_transform: re-embedding a noisy copy moves the points by about the noise
    X, _ = make_s_curve(600, random_state=0)
    model = SAKE(n_neighbors=10).fit(X)
    noise = 0.01
    Z_noisy = model.transform(X + noise * np.random.default_rng(0).normal(size=X.shape))
    rms = np.sqrt(np.mean(np.sum((Z_noisy - model.embedding_) ** 2, axis=1)))
    assert rms < 4 * noise * np.sqrt(3)


def test_manifold_pipeline_on_blobs():
    # test_isomap.py / test_locally_linear.py::test_pipeline: blobs (disconnected: embedded piece by piece)
    X, y = make_blobs(random_state=0)
    clf = Pipeline([("sake", SAKE()), ("clf", KNeighborsClassifier())])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SakeWarning)
        clf.fit(X, y)
        assert clf.score(X, y) > 0.9


@pytest.mark.parametrize("container", [sp.csr_matrix, sp.csr_array, sp.csc_matrix])
def test_manifold_sparse_input(container):
    # test_isomap.py::test_sparse_input: sparse coordinates give the dense result
    X, _ = swiss_roll(300, seed=1)
    dense = SAKE(n_neighbors=10).fit(X)
    sparse = SAKE(n_neighbors=10).fit(container(X))
    assert np.array_equal(sparse.embedding_, dense.embedding_)
    assert np.array_equal(sparse.transform(container(X[:20])), dense.transform(X[:20]))


def test_manifold_dtypes_and_list_and_integer_input():
    # test_isomap.py::test_isomap_dtype_equivalence, test_locally_linear.py::test_integer_input
    X, _ = swiss_roll(400, seed=2)
    Z64 = SAKE(n_neighbors=10).fit_transform(X)
    model32 = SAKE(n_neighbors=10).fit(X.astype(np.float32))
    assert model32.embedding_.dtype == np.float64 and affine_error(model32.embedding_, Z64) < 1e-3
    assert np.array_equal(SAKE(n_neighbors=10).fit_transform(X.tolist()), Z64)
    grid = np.stack(np.meshgrid(np.arange(20), np.arange(20), indexing="ij"), -1).reshape(-1, 2)
    Xi = np.c_[grid, np.full(grid.shape[0], 7)]  # an integer-valued plane in R^3 (many tied distances)
    Zi = SAKE(n_neighbors=8).fit_transform(Xi)
    assert rigid_error(Zi, grid.astype(float)) < 1e-6


def test_manifold_n_components_checks():
    # n_components == n_features embeds flat data as itself (up to a rigid motion); more is refused
    X = np.random.default_rng(3).uniform(size=(300, 2))
    Z = SAKE(n_components=2, n_neighbors=8).fit_transform(X)
    assert rigid_error(Z, X) < 1e-8
    with pytest.raises(ValueError, match="n_components = 3 must not exceed n_features = 2"):
        SAKE(n_components=3).fit(X)


def test_manifold_multiple_connected_components_warn_and_embed():
    # test_isomap.py::test_multiple_connected_components: warn, then embed
    X = np.r_[swiss_roll(300, seed=4)[0], swiss_roll(300, seed=5)[0] + 100.0]
    with pytest.warns(SakeWarning, match="2 components of sizes 300, 300"):
        model = SAKE(n_neighbors=10).fit(X)
    assert model.embedding_.shape == (600, 2) and list(model.component_sizes_) == [300, 300]
    with pytest.raises(ValueError, match="components to 'refuse'|disconnected"):
        SAKE(n_neighbors=10, components="refuse").fit(X)


def test_feature_names_out_and_column_transformer():
    X, _ = swiss_roll(300, seed=6)
    model = SAKE(n_neighbors=10).fit(X)
    assert list(model.get_feature_names_out()) == ["sake0", "sake1"]
    ct = ColumnTransformer([("emb", SAKE(n_neighbors=10), [0, 1, 2])]).fit(X)
    assert list(ct.get_feature_names_out()) == ["emb__sake0", "emb__sake1"]


def test_fitted_attributes_have_their_documented_shapes():
    X, _ = swiss_roll(400, seed=7)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model = SAKE(n_neighbors=10).fit(X)
    failed = any("self-check" in str(w.message) and w.category is SakeWarning for w in caught)
    assert failed == bool(model.check_["failures"])
    assert model.distortion_.shape == (400,) and isinstance(model.spectral_gap_, float)
    assert model.eigenvalues_.shape == (4,)  # modes = n_components + 2
    assert SAKE(n_neighbors=10, modes=3).fit(X).eigenvalues_.shape == (3,)
    pre = SAKE(metric="precomputed").fit(kneighbors_graph(X, 10, mode="distance"))
    assert pre.eigenvalues_.shape == (2,) and pre.noise_level_ is None
    assert isinstance(model.noise_level_, float) and model.noise_level_ > 0
    assert model.component_labels_.shape == (400,)


# --- parameters --------------------------------------------------------------------------------------

INVALID = [
    ("n_components", 1.5),
    ("n_components", "2"),
    ("n_components", True),
    ("n_components", None),
    ("n_components", 2.5),
    ("n_components", 0),
    ("tol", -1.0),
    ("n_neighbors", "5"),
    ("n_neighbors", 0),
    ("chunk_size", 0),
    ("chunk_size", -1),
    ("n_neighbors", 2.7),
    ("components", "largest"),
    ("metric", "cosine"),
    ("modes", 0),
    ("geodesic_correction", "yes"),
    ("random_state", -1),
    ("neighbors_algorithm", "fast"),
]


@pytest.mark.parametrize("name, value", INVALID)
def test_invalid_parameter_raises_naming_it(name, value):
    X, _ = swiss_roll(100, seed=0)
    with pytest.raises((ValueError, TypeError), match=f"'{name}' parameter"):
        SAKE(**{name: value}).fit(X)


#: parameter rows of the config only, with the reason the estimator has no such parameter
CONFIG_ONLY = {
    "solve.method": "the factorization is chosen per machine (auto) in memory",
    "solve.warm_start": "it starts from the embedding.h5 of an earlier run",
    "engine.kind": "the estimator places the points in its own process",
    "engine.workers": "the estimator places the points in its own process",
    "engine.scheduler": "the estimator places the points in its own process",
}


def test_every_config_parameter_has_an_estimator_name():
    assert set(SAKE().get_params()) == {p.name for p in PARAMS if p.name is not None}
    assert {p.key for p in PARAMS if p.name is not None and p.key} == set(BY_KEY) - set(CONFIG_ONLY)
    assert all(BY_KEY[key].name is None for key in CONFIG_ONLY)
    for p in PARAMS:
        if p.name is not None:
            assert SAKE().get_params()[p.name] == p.default


CONFIG_WORDS = re.compile(r"(?<![\w.])(" + "|".join(re.escape(k) for k in BY_KEY) + r")(?![\w])")


def _estimator_messages():
    """Every error and warning message of the estimator's error paths."""
    X, _ = swiss_roll(60, seed=0)
    cases = [
        dict(n_neighbors=80),
        dict(n_geodesic_neighbors=2),
        dict(n_geodesic_neighbors=1),
        dict(modes=1),
        dict(n_components=4),
        dict(components="refuse", n_neighbors=3),
    ]
    messages = []
    blobs = np.r_[X, X + 100.0]
    for params in cases:
        with pytest.raises((ValueError, TypeError)) as info:
            SAKE(**params).fit(blobs if params.get("components") else X)
        messages.append(str(info.value))
    for name, value in INVALID:
        with pytest.raises((ValueError, TypeError)) as info:
            SAKE(**{name: value}).fit(X)
        messages.append(str(info.value))
    with pytest.raises(ValueError) as info:
        SAKE(n_neighbors=9, metric="precomputed").fit(kneighbors_graph(X, 8, mode="distance"))
    messages.append(str(info.value))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        SAKE(n_neighbors=4, n_geodesic_neighbors=50).fit(blobs)
        SAKE(metric="precomputed").fit(kneighbors_graph(blobs, 8, mode="distance"))
    messages += [str(w.message) for w in caught if issubclass(w.category, SakeWarning)]
    return messages


def test_estimator_messages_never_name_a_config_key():
    messages = _estimator_messages()
    assert len(messages) > 20 and any("n_neighbors" in m for m in messages)
    assert any("n_geodesic_neighbors" in m for m in messages)
    offending = [m for m in messages if CONFIG_WORDS.search(m)]
    assert offending == []


# --- measured: precomputed graphs, digits ------------------------------------------------------------


def test_precomputed_s_curve_at_least_as_accurate_as_isomap_on_the_same_graph():
    X, t = make_s_curve(1500, random_state=0)
    U = np.c_[t, X[:, 1]]
    A = kneighbors_graph(X, 12, mode="distance")
    iso = Isomap(n_neighbors=11, metric="precomputed").fit_transform(A)  # Isomap asks for one more than it uses
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model = SAKE(metric="precomputed").fit(A)
    # measured: SAKE from the graph 0.0132, Isomap on the same graph 0.0163 (SAKE on the coordinates 5.7e-4)
    assert affine_error(model.embedding_, U) <= affine_error(iso, U)
    assert model.edge_stretch_ < 0.05
    assert not any("folds the precomputed graph" in str(w.message) for w in caught)


def test_precomputed_fold_is_reported():
    from sakecli.core.precomputed import edge_stretch

    X, t = make_s_curve(600, random_state=1)
    A = kneighbors_graph(X, 10, mode="distance")
    G = SAKE(metric="precomputed").fit(A).graph_
    folded = np.c_[t, np.zeros_like(t)]  # the sheet collapsed onto its long axis
    assert (
        edge_stretch(folded, G) > 0.12 > edge_stretch(Isomap(n_neighbors=9, metric="precomputed").fit_transform(A), G)
    )


def component_layout(Z, labels):
    """(overlap: bounding boxes of two components intersect, max over components of gap / own diameter)."""
    from scipy.spatial.distance import cdist, pdist

    parts = [Z[labels == c] for c in np.unique(labels)]
    boxes = [(p.min(axis=0), p.max(axis=0)) for p in parts]
    overlap = any(
        np.all(boxes[a][0] <= boxes[b][1]) and np.all(boxes[b][0] <= boxes[a][1])
        for a in range(len(parts))
        for b in range(a + 1, len(parts))
    )
    ratio = max(
        min(cdist(p, q).min() for j, q in enumerate(parts) if j != i) / pdist(p).max() for i, p in enumerate(parts)
    )
    return overlap, ratio


def test_digits_two_components_laid_out_side_by_side():
    X = load_digits().data
    with pytest.warns(SakeWarning, match="2 components of sizes 1770, 27"):
        model = SAKE(n_neighbors=6).fit(X)
    overlap, ratio = component_layout(model.embedding_, model.component_labels_)
    assert not overlap and ratio <= 1.0
    # new points beside the 27-point piece land on it (noisy 64-D points: placed by their principal coordinates
    # and projected onto their patch's fit, as the training points were; median move 0.9, at most 16.8 of 52)
    small = np.flatnonzero(model.component_labels_ == 1)
    placed = model.transform(X[small] + 0.3)
    moved = np.abs(placed - model.embedding_[small]).max(axis=1)
    assert np.median(moved) < 0.05 * np.ptp(model.embedding_[small], axis=0).max()
    big = model.embedding_[model.component_labels_ == 0]
    nearest_small = np.min(np.linalg.norm(placed[:, None] - model.embedding_[small][None], axis=2), axis=1)
    assert np.all(nearest_small < np.min(np.linalg.norm(placed[:, None] - big[None], axis=2), axis=1))


def test_fits_the_core_cannot_make_are_refused_naming_the_parameter():
    rng = np.random.default_rng(0)
    X = rng.standard_normal((120, 3))
    # one neighbour splits the graph into pieces of two or three points, too few to embed each
    with pytest.raises(ValueError, match="splits the data into .* Raise n_neighbors"):
        SAKE(n_neighbors=1).fit(X)
    # the default k and K are measured on distances, which would overflow
    with pytest.raises(ValueError, match="rescale the data"):
        SAKE().fit(X * 1e300)
    # neighborhoods of 4 points along a line that do not overlap: the embedding is not determined
    with pytest.raises(ValueError, match="do not overlap enough .* raise n_geodesic_neighbors"):
        SAKE(n_components=1, n_neighbors=20, n_geodesic_neighbors=3).fit(X[:, :1])


def test_the_parameters_are_keyword_only_as_in_scikit_learn():
    with pytest.raises(TypeError):
        SAKE(3)
    assert SAKE(n_components=3).n_components == 3
