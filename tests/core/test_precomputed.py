"""metric='precomputed' against Isomap on the same distance graph, and the too-sparse report.

Measured figures are in the docstring of sakecli/core/precomputed.py and in
benchmarks/bench_quality.py (precomputed section).
"""

import warnings

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.spatial.distance import cdist
from sklearn.datasets import make_s_curve
from sklearn.manifold import Isomap
from sklearn.neighbors import kneighbors_graph

from sakecli import SAKE
from sakecli.core.geodesic import landmark_mds, maxmin_landmarks
from sakecli.core.precomputed import stress_polish
from sakecli.core.quality import affine_error, rigid_error
from sakecli.data.generators import flat_patch, swiss_roll
from sakecli.data.shapes import cone_strip
from sakecli.errors import SakeWarning


def s_curve(n, seed):
    X, t = make_s_curve(n, random_state=seed)
    return X, np.c_[t, X[:, 1]]


def fit_recording(A):
    """SAKE(metric='precomputed') on A and the messages of the SakeWarnings it raised."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model = SAKE(metric="precomputed").fit(A)
    return model, [str(w.message) for w in caught if issubclass(w.category, SakeWarning)]


def isomap_error(A, g, U):
    return affine_error(Isomap(n_neighbors=g - 1, metric="precomputed").fit_transform(A), U)  # it asks for g


@pytest.mark.parametrize("make, seed, bound", [(s_curve, 0, 0.2), (swiss_roll, 1, 0.6)])
def test_sparse_graph_embedded_more_accurately_than_by_isomap(make, seed, bound):
    # measured: S-curve 0.0020 against Isomap's 0.0285 (0.108 with the spectral start alone, 0.0097 without
    # the stress polish); roll 0.0129 / 0.0380 (0.159, 0.0163)
    X, U = make(800, seed=seed) if make is swiss_roll else make(800, seed)
    A = kneighbors_graph(X, 10, mode="distance")
    model, messages = fit_recording(A)
    assert affine_error(model.embedding_, U) <= bound * isomap_error(A, 10, U)
    assert not any("too sparse" in m for m in messages)
    assert model.check_["failures"] == []


def test_each_piece_of_a_disconnected_graph_gets_the_geodesic_start():
    # two S-curves apart: measured 0.0097 and 0.0116 against Isomap's 0.0285 and 0.0383 on each piece alone
    (X1, U1), (X2, U2) = s_curve(800, 0), s_curve(600, 10)
    A = kneighbors_graph(np.r_[X1, X2 + 20.0], 10, mode="distance")
    model, messages = fit_recording(A)
    assert list(model.component_sizes_) == [800, 600] and any("2 components" in m for m in messages)
    for rows, X, U in [(slice(0, 800), X1, U1), (slice(800, None), X2, U2)]:
        alone = isomap_error(kneighbors_graph(X, 10, mode="distance"), 10, U)
        assert affine_error(model.embedding_[rows], U) <= 0.6 * alone
    assert model.check_["failures"] == []


def test_short_cut_graph_keeps_the_spectral_start():
    # the roll's kNN graph of 30 short-cuts between the sheets: Isomap and the geodesic start fold (measured
    # Isomap 0.47), the spectral start does not (0.0048), and its misfit is the lower
    X, U = swiss_roll(1500, seed=0)
    A = kneighbors_graph(X, 30, mode="distance")
    model, messages = fit_recording(A)
    assert affine_error(model.embedding_, U) < 0.05 < isomap_error(A, 30, U)
    assert not any("too sparse" in m for m in messages)
    assert stress_polish(model.embedding_, model.graph_) is None  # 23% of its edges short-cut: no polish


@pytest.mark.parametrize("k", [10, 13])
def test_a_thin_strip_keeps_the_geodesic_start_and_beats_isomap(k):
    # the graph's unfoldings of a strip a few edges wide are biased: the spectral map fits them better
    # than the geodesic start's finish does (by 1.3-1.6x here) and is bent (affine_error 0.20 at k = 10,
    # 2.4x Isomap's, when the better fit was kept)
    X, U = cone_strip(1500, seed=0)
    A = kneighbors_graph(X, k, mode="distance")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SakeWarning)
        model = SAKE(metric="precomputed").fit(A)
    iso = affine_error(Isomap(n_neighbors=k - 1, metric="precomputed").fit_transform(A), U)
    assert affine_error(model.embedding_, U) < 0.7 * iso


def test_stress_polish_restores_the_exact_edge_lengths():
    X, U = flat_patch(400, seed=3)
    A = kneighbors_graph(X, 10, mode="distance")
    G = (A.maximum(A.T)).tocsr()
    start = U + 0.003 * np.random.default_rng(0).standard_normal(U.shape)  # about a tenth of an edge
    polished = stress_polish(start, G)
    assert rigid_error(polished, U) < 0.1 * rigid_error(start, U)


def test_too_sparse_graph_is_reported():
    # 5 neighbours: the local unfoldings misfit the result by 7.6% (measured), above precomputed.MISFIT_LIMIT
    X, U = s_curve(500, 0)
    model, messages = fit_recording(kneighbors_graph(X, 5, mode="distance"))
    sparse = [m for m in messages if "too sparse to tell" in m]
    assert len(sparse) == 1 and "store more neighbours" in sparse[0]
    assert any("too sparse" in f for f in model.check_["failures"])
    assert model.embedding_.shape == (500, 2)


def test_landmark_mds_recovers_a_flat_point_set():
    X, U = flat_patch(300, seed=2)
    A = sp.csr_matrix(cdist(X, X))  # every pair stored: shortest paths are the distances
    rows, distances = maxmin_landmarks(A, 20)
    assert len(set(rows.tolist())) == 20
    np.testing.assert_allclose(distances, cdist(X[rows], X), atol=1e-12)
    assert affine_error(landmark_mds(rows, distances, 2), U) < 1e-10


def test_unscaled_output_is_checked_at_the_local_scale():
    # rescale=False returns unit-variance principal axes; the self-check is of the finished map before that
    X, U = s_curve(800, 0)
    A = kneighbors_graph(X, 10, mode="distance")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model = SAKE(metric="precomputed", rescale=False).fit(A)
    assert not any("self-check" in str(w.message) for w in caught)
    np.testing.assert_allclose(np.mean(model.embedding_**2, axis=0), 1.0)
    assert affine_error(model.embedding_, U) <= 0.6 * isomap_error(A, 10, U)
