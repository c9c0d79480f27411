"""Embedding quality across parameters, sizes, noise and dimension (affine_error against truth)."""

import pytest
from sklearn.manifold import Isomap

from sakecli import SAKE
from sakecli.core.quality import affine_error, rigid_error
from sakecli.data import generators as gen

GRID = [(10, 10), (12, 12), (10, 20), (8, 24), (10, 30)]


def _errors(X, U, **kw):
    Z = SAKE(**kw).fit_transform(X)
    return affine_error(Z, U), rigid_error(Z, U)


@pytest.mark.parametrize("n", [2000, 10000])
def test_clean_roll_every_parameter_pair(n):
    X, U = gen.swiss_roll(n, seed=0)
    for k, K in GRID:
        aff, rig = _errors(X, U, n_neighbors=k, n_geodesic_neighbors=K)
        assert aff <= 5e-3, (n, k, K, aff)
        # the output has true lengths: a rigid fit is nearly as good as an affine one
        assert rig <= 1.1 * aff + 1e-4, (n, k, K, aff, rig)


@pytest.mark.slow
def test_clean_roll_50000_every_parameter_pair():
    X, U = gen.swiss_roll(50000, seed=0)
    for k, K in GRID:
        aff, _ = _errors(X, U, n_neighbors=k, n_geodesic_neighbors=K)
        assert aff <= 5e-3, (k, K, aff)


def test_defaults_on_clean_roll():
    X, U = gen.swiss_roll(2000, seed=0)
    model = SAKE()
    Z = model.fit_transform(X)
    assert affine_error(Z, U) <= 3e-3
    assert model.noise_level_ < 2e-3


@pytest.mark.parametrize("kind,paper", [("gaussian", (15, 75)), ("sparse", (15, 30))])
def test_noisy_rolls_beat_isomap(kind, paper):
    if kind == "gaussian":
        X, U = gen.swiss_roll_gaussian_noise(2000, seed=0)
    else:
        X, U = gen.swiss_roll_sparse_noise(2000, seed=0)
    isomap = min(affine_error(Isomap(n_neighbors=k).fit_transform(X), U) for k in (10, 15))
    default, _ = _errors(X, U)
    at_paper, _ = _errors(X, U, n_neighbors=paper[0], n_geodesic_neighbors=paper[1])
    assert default <= isomap, (default, isomap)
    assert at_paper <= isomap, (at_paper, isomap)


def test_bent_box_in_R5_is_recovered():
    X, U = gen.bent_box(3000, seed=0)
    aff, rig = _errors(X, U, n_components=3)
    assert aff <= 1e-3
    assert rig <= 1.5 * aff


def test_normalized_eigenproblem_keeps_a_short_axis_among_the_lowest_modes():
    # height-5 roll (aspect 18:1): with the identity normalization the height sorts above harmonics of
    # the long axis; with the local variance form both affine functions are the two lowest modes
    from sakecli.core import assemble, solve
    from sakecli.core import steps as pl

    X, U = gen.swiss_roll(2000, seed=0, height=5)
    g = pl.step_graph(X, 8)
    nb = pl.step_neighborhoods(g["graph"], 16)
    loc = pl.step_local(X, nb["index"], g["graph"], 2)
    Q = pl.step_assemble(nb["index"], loc["basis"])
    N = assemble.local_variance_form(nb["index"])
    w_n, V_n, _ = solve.lowest_eigenvectors(Q, 3, normalization=N)
    w_i, V_i, _ = solve.lowest_eigenvectors(Q, 3)
    assert affine_error(V_n[:, :2], U) <= 0.5 * affine_error(V_i[:, :2], U)
    # the spectral gap after the affine modes: a non-affine mode sits right above the height with N = I
    assert w_n[2] / w_n[1] >= 20
    assert w_i[2] / w_i[1] <= 3


def test_sparse_noise_on_a_dense_roll_counts_as_noise():
    # 10% of 50,000 points moved off the roll: the clean points' patches no longer reach them, so the
    # median patch is clean (3.8e-11) although the data are not; the noise level is a high percentile
    from sakecli.core import policy

    X, _ = gen.swiss_roll_sparse_noise(n=50000)
    k, K, noise = policy.resolve_neighbors(X, 2, denoise="none")
    assert noise > 10 * policy.NOISE_THRESHOLD and (k, K) == policy.default_neighbors(2, noisy=True)
    # projected onto the roll first (graph.denoise: auto), the points take the clean defaults
    assert policy.resolve_neighbors(X, 2)[:2] == policy.default_neighbors(2, noisy=False)
    for clean in (gen.swiss_roll(50000, seed=0)[0], gen.swiss_roll(2000, seed=3, height=3.0)[0]):
        assert policy.resolve_neighbors(clean, 2)[2] < policy.NOISE_THRESHOLD / 5
