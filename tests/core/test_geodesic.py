"""The geodesic start (sakecli/core/geodesic.py): when a failed spectral embedding of points is finished from
the graph's geodesic distances instead, and that the (k, K) retry still judges the spectral start."""

import os
import sys
import warnings

import numpy as np
import pytest

from sakecli.core import geodesic
from sakecli.core.selfcheck import BEFORE_FINISH

sys.path.insert(
    0, os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), "benchmarks")
)


def _spectral(energy, output_failures, spectral_failures=2):
    failures = [f"check {i}" for i in range(output_failures)]
    failures += [f"{BEFORE_FINISH}check {i}" for i in range(spectral_failures)]
    return {"Z": np.zeros((3, 2)), "alignment_energy": energy, "check": {"failures": failures, "distortion": 0.3}}


@pytest.mark.parametrize(
    "energy, failures, kept",
    [
        (0.04, 1, True),  # fits far better, no more failed output checks than the spectral output
        (0.04, 0, True),
        (0.04, 2, False),  # fits better, but fails a check the spectral output passes
        (0.095, 1, False),  # within the margin: not evidence enough
        (0.2, 0, False),
    ],
)
def test_the_geodesic_finish_is_kept_only_when_it_fits_better_with_no_more_failed_checks(
    monkeypatch, energy, failures, kept
):
    alt = {
        "Z": np.ones((3, 2)),
        "alignment_energy": energy,
        "check": {"failures": [f"other {i}" for i in range(failures)], "distortion": 0.05},
        "relative_position_error": np.zeros(3),
    }
    monkeypatch.setattr(geodesic, "finish_geodesic_start", lambda *a, **k: alt)
    res = _spectral(0.1, 1)
    out = geodesic.rescued_by_geodesic_start(res, None, None, None, None, 2)
    if kept:
        assert out["selected"] == "geodesic" and out["Z"] is alt["Z"] and out["check"] is alt["check"]
        # the retry still compares the spectral start's output
        assert out["spectral_failures"] == res["check"]["failures"] and out["spectral_distortion"] == 0.3
    else:
        assert out is res


def test_a_folded_cluttered_torus_patch_is_finished_from_its_geodesic_distances(tmp_path, write_config, sake):
    # a held-out random manifold (benchmarks/bench_random.py --case 754804217): a torus patch with 10% clutter
    # whose spectral start folds at every (k, K) tried; its geodesic finish passes the self-check
    from random_manifolds import draw_case

    from sakecli import SAKE
    from sakecli.core.quality import affine_error
    from sakecli.io.hdf5 import read_result

    case = draw_case(754804217)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model = SAKE(n_components=2).fit(case.X)
    Z, inlier = model.embedding_, case.inlier & np.isfinite(model.embedding_).all(axis=1)
    assert affine_error(Z[inlier], case.U[inlier]) < 0.03  # 0.11 from the spectral start; Isomap 0.12
    assert all(failures for _, _, failures in model.tried_neighbors_)  # every spectral start failed
    assert not [w for w in caught if w.category.__name__ == "SakeWarning"]  # the output passes
    # sake run: the same bits, the start recorded and said
    np.save(tmp_path / "torus.npy", case.X)
    res = sake("run", write_config({"data": {"path": str(tmp_path / "torus.npy")}, "dim": 2}))
    assert res.exit_code == 0, res.output
    assert "finish         started from the graph's geodesic distances" in res.output
    sol = read_result(str(tmp_path / "run" / "embedding.h5"), "solve")
    assert sol.selected_modes == "geodesic" and sol.spectral_failures and not sol.check_failures
    assert sol.Z.tobytes() == Z.tobytes()
