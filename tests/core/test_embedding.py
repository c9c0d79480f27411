"""Embedding quality promised by the pipeline (affine_error / rigid_error against truth)."""

import numpy as np
import pytest

from sakecli import SAKE
from sakecli.core.quality import affine_error, rigid_error
from sakecli.data.generators import flat_patch, swiss_roll


@pytest.mark.parametrize("k,K", [(8, 16), (10, 20), (8, 24), (15, 30)])
def test_flat_patch_is_recovered_exactly(k, K):
    X, U = flat_patch(2000, seed=0)
    Z = SAKE(n_neighbors=k, n_geodesic_neighbors=K).fit_transform(X)
    assert affine_error(Z, U) <= 1e-6
    assert rigid_error(Z, U) <= 1e-6


def test_clean_swiss_roll_12_12():
    X, U = swiss_roll(2000, seed=0)
    model = SAKE(n_neighbors=12, n_geodesic_neighbors=12)
    Z = model.fit_transform(X)
    assert affine_error(Z, U) <= 3e-3
    assert rigid_error(Z, U) <= 5e-3
    assert model.eigenvalues_.shape[0] >= 2
    assert np.all(model.eigenvalues_ >= -1e-12)


def test_without_rescale_output_is_only_affine_correct():
    X, U = swiss_roll(2000, seed=0)
    Z = SAKE(n_neighbors=12, n_geodesic_neighbors=12, rescale=False).fit_transform(X)
    assert affine_error(Z, U) <= 3e-3
    assert rigid_error(Z, U) > 0.5  # orthonormal eigenvectors have the wrong scale


def test_correction_matters_on_the_roll():
    X, U = swiss_roll(2000, seed=0)
    with_c = affine_error(SAKE(n_neighbors=12, n_geodesic_neighbors=12).fit_transform(X), U)
    without = affine_error(SAKE(n_neighbors=12, n_geodesic_neighbors=12, geodesic_correction=False).fit_transform(X), U)
    assert with_c < without


def test_estimator_is_deterministic_and_checks_input():
    X, _ = swiss_roll(500, seed=1)
    a = SAKE().fit_transform(X)
    b = SAKE().fit_transform(X)
    assert a.tobytes() == b.tobytes()
    with pytest.raises(ValueError):
        SAKE().fit(np.full((10, 3), np.nan))
    with pytest.raises(ValueError):
        SAKE(n_components=0).fit(X)
    params = SAKE(n_neighbors=7).get_params()
    assert params["n_neighbors"] == 7
