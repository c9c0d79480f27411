"""The three steps of a deformation: the rest shape's neighborhoods and poles, the spectral pose (Q of Eq. 2, its
lowest eigenvectors, the affine fit to the handles) and its refinement.

:class:`~sakecli.core.deform.deformer.Deformer` runs them for :func:`sakecli.deform` and :class:`sakecli.Deformer`;
``sake deform`` runs the same functions one by one, each under its checkpoint.  Each takes the deformation's
options as one object (``sakecli.params.DeformOptions``, or anything with its fields: ``K``, ``rings``, ``poles``,
``w_H``, ``w_c``, ``w_v``, ``w_b``, ``refine``, ``seed``, ``tol``), its values already checked, and reads the
fields it uses.
"""

import time

import numpy as np

from ..errors import DataError
from ..solve import default_shift, factorize_shifted
from .inputs import normalize
from .mesh import point_normals, vertex_normals
from .multilaplacian import deformation_q
from .neighborhoods import check_connected, knn_neighborhoods, ragged, ring_neighborhoods
from .poles import inside_poles, pole_neighborhoods
from .refine import Refiner, refine_pairs, truss_pairs
from .solve import affine_fit, lowest_block

#: default number of nearest neighbours of each point (paper §2.2: k = 4d, K in [k, 8k])
DEFAULT_K = 12


#: CHOLMOD's fill-reducing ordering of Q - sigma I: AMD, whose analysis of the bunny's Q (10,002 points, 455,054
#: nonzeros) took 0.03-0.07 s against METIS's 0.23-0.32 s for 2% more fill, the larger part of one pose's
#: factorization (benchmarks/results/deform_motions_notes.md)
Q_ORDERING = "amd"


def unit_frame(rest, points):
    """Points in the normalized frame of :func:`deform_neighborhoods` (centre 0, unit bounding-box diagonal)."""
    return (points - rest["centre"]) / rest["diag"]


def in_input_frame(rest, positions):
    """The samples' rows of normalized positions (samples, then poles), in the input's coordinates."""
    return positions[: rest["nb_ptr"].size - 1] * rest["diag"] + rest["centre"]


def nearest_count(options):
    """The K of the nearest-neighbour neighborhoods: ``options.K``, None: :data:`DEFAULT_K`; None with ``rings``."""
    if options.rings is not None:
        return None
    return DEFAULT_K if options.K is None else int(options.K)


def deform_neighborhoods(X, faces, options):
    """First step: the rest shape's neighborhoods and inside poles (no handles needed).

    Parameters
    ----------
    X : (n, 3) and faces : (f, 3) or None, checked by :func:`~sakecli.core.deform.inputs.check_geometry`
    options : the deformation's options (``K``, ``rings``, ``poles`` and ``seed`` used)

    Returns
    -------
    dict with centre (3,), diag (float): the normalization; P (n + m, 3) the normalized rest positions of
    the samples, then of the m inside poles; nb_ptr, nb_idx: the samples' neighborhoods; pole_ptr,
    pole_idx: the poles' neighborhoods (ragged, global indices); pole_radii (m,); seconds
    """
    t0 = time.perf_counter()
    n = X.shape[0]
    centre, diag = normalize(X)
    Xn = (X - centre) / diag
    rings, poles, K = options.rings, options.poles, nearest_count(options)  # K >= 4, rings >= 1: checked
    if rings is not None:
        if faces is None:
            raise DataError("neighborhoods by mesh rings need faces; give faces or use K nearest neighbours")
        surface = ring_neighborhoods(n, faces, int(rings))
    else:
        if K >= n:
            raise DataError(f"K = {K} nearest neighbours needs more than {K} points; the input has {n}")
        surface = knn_neighborhoods(Xn, K)
    check_connected(n, *surface, f"{K} nearest neighbours" if rings is None else f"{int(rings)} mesh rings")
    P, pole_nb, pole_radii = Xn, [], np.zeros(0)
    if poles:
        # a mesh gives outward normals and a winding-number inside test; a point set, oriented PCA normals
        normals = vertex_normals(Xn, faces) if faces is not None else point_normals(Xn)
        pts, pole_radii, contacts = inside_poles(Xn, normals, int(poles), faces=faces, seed=options.seed)
        if len(pts):
            P = np.vstack([Xn, pts])
            pole_nb = pole_neighborhoods(pts, pole_radii, contacts, n)
    pole_ptr, pole_idx = ragged(pole_nb)
    return {
        "centre": centre,
        "diag": diag,
        "P": P,
        "nb_ptr": surface[0],
        "nb_idx": surface[1],
        "pole_ptr": pole_ptr,
        "pole_idx": pole_idx,
        "pole_radii": pole_radii,
        "seconds": time.perf_counter() - t0,
    }


def pole_lists(rest):
    """The poles' neighborhoods of :func:`deform_neighborhoods` as a list of arrays."""
    ptr, idx = rest["pole_ptr"], rest["pole_idx"]
    return [idx[ptr[p] : ptr[p + 1]] for p in range(ptr.size - 1)]


def deform_spectral(rest, H, T, options, cache=None):
    """Second step: Q of Eq. (2), its factorization, the eigenvectors and the affine fit (``w_H``, ``w_c``,
    ``w_v``, ``seed`` and ``tol`` of the options used).

    ``cache`` (a dict kept by a caller across targets, the other arguments unchanged) keeps what does not
    depend on the targets: the rest part of Q, the handles' neighborhoods and the symbolic analysis of the
    factorization (Q's sparsity pattern is the same for every targets).

    Returns
    -------
    dict with positions (n + m, 3) normalized (samples, then poles), affine (3, 4) the fitted map in the
    normalized frame, eigenvalues (3,), handle_residual (h,) normalized, timings {build, factor,
    eigensolve}, factorization, diagnostics (the sizes of :func:`deformation_q`, the solver counts of
    :func:`lowest_block`)
    """
    timings = {}
    t0 = time.perf_counter()
    P = rest["P"]
    Tn = unit_frame(rest, T)
    Q, qinfo = deformation_q(
        P, (rest["nb_ptr"], rest["nb_idx"]), H, Tn, pole_lists(rest), options.w_H, options.w_c, options.w_v, cache
    )
    timings["build"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    solve, factor_method = factorize_shifted(
        Q,
        default_shift(Q, intrinsic_dim=None),
        symbolic=None if cache is None else cache.setdefault("symbolic", {}),
        ordering=Q_ORDERING,
    )
    timings["factor"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    values, vectors, sinfo = lowest_block(Q, 3, P, seed=options.seed, tol=options.tol, solve=solve)
    Zn, A = affine_fit(vectors, H, Tn)
    timings["eigensolve"] = time.perf_counter() - t0
    return {
        "positions": Zn,
        "affine": A,
        "eigenvalues": values,
        "handle_residual": np.linalg.norm(Zn[H] - Tn, axis=1),
        "timings": timings,
        "factorization": factor_method,
        "diagnostics": {**qinfo, **sinfo},
    }


def make_refiner(rest, faces, H, options):
    """The :class:`~sakecli.core.deform.refine.Refiner` of a rest shape: its pairs (mesh edges or neighborhoods) and
    the poles' trusses (pole -> skeletal neighbours and contacts, weighted ``w_v`` x the mean pair weight), bending
    stiffness ``w_b``."""
    P = rest["P"]
    n = rest["nb_ptr"].size - 1
    pairs, wts = refine_pairs(P[:n], faces, rest["nb_ptr"], rest["nb_idx"])
    pole_nb = pole_lists(rest)
    if pole_nb:
        tp, tw = truss_pairs(pole_nb, options.w_v * float(np.mean(wts)))
        pairs, wts = np.r_[pairs, tp], np.r_[wts, tw]
    return Refiner(P, pairs, wts, H, bending=options.w_b)


def deform_refine(rest, spectral, faces, H, T, iterations, options, refiner=None):
    """Last step: ``iterations`` rigidity iterations from the spectral result (none: a copy).

    ``refiner`` is the :func:`make_refiner` of these arguments when the caller keeps one.

    Returns
    -------
    dict with positions (n + m, 3) normalized, handle_residual (h,) normalized, refined (bool), seconds
    """
    if not iterations:
        return {
            "positions": spectral["positions"],
            "handle_residual": spectral["handle_residual"],
            "refined": False,
            "seconds": 0.0,
        }
    t0 = time.perf_counter()
    Tn = unit_frame(rest, T)
    ref = refiner if refiner is not None else make_refiner(rest, faces, H, options)
    Zr = ref.run(spectral["positions"], Tn, int(iterations))
    return {
        "positions": Zr,
        "handle_residual": np.linalg.norm(Zr[H] - Tn, axis=1),
        "refined": True,
        "seconds": time.perf_counter() - t0,
    }


def deform_info(rest, spectral, final):
    """The diagnostics dict of one pose (:func:`sakecli.deform`'s ``return_info``, deform.h5's) from the three
    steps, in the input's frame."""
    n = rest["nb_ptr"].size - 1
    centre, diag = rest["centre"], rest["diag"]
    # the fitted affine map in the input's coordinates: spectral z = A_in [1, q]
    A_in = spectral["affine"] * diag
    A_in[:, 0] += centre
    timings = {"neighborhoods": rest["seconds"], **spectral["timings"]}
    if final["refined"]:
        timings["refine"] = final["seconds"]
    return {
        "poles": final["positions"][n:] * diag + centre,
        "rest_poles": rest["P"][n:] * diag + centre,
        "pole_radii": rest["pole_radii"] * diag,
        "eigenvalues": np.r_[0.0, spectral["eigenvalues"]],
        "handle_residual": final["handle_residual"],
        "spectral_handle_residual": spectral["handle_residual"],
        "spectral": in_input_frame(rest, spectral["positions"]),
        "affine": A_in,
        "timings": timings,
        "diag": diag,
        "factorization": spectral["factorization"],
        **spectral["diagnostics"],
    }


def warm_info(rest, final):
    """The diagnostics of a pose warm-started from the previous one (no spectral solve), in the input's frame."""
    n = rest["nb_ptr"].size - 1
    centre, diag = rest["centre"], rest["diag"]
    return {
        "poles": final["positions"][n:] * diag + centre,
        "rest_poles": rest["P"][n:] * diag + centre,
        "pole_radii": rest["pole_radii"] * diag,
        "handle_residual": final["handle_residual"],
        "timings": {"refine": final["seconds"]},
        "diag": diag,
        "n_poles": int(rest["pole_ptr"].size - 1),
        "start": "previous",
    }
