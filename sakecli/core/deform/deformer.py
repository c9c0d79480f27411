"""Spectral as-rigid-as-possible deformation of meshes and point sets (paper §4).

The deformed positions are the lowest eigenvectors of a quadratic form Q
(Eq. 2) made of multi-Laplacians: one per point (its K nearest neighbours or
its mesh rings, built from the rest positions), one extra per handle (built
from the *target* positions of the other handles), and one per inside pole (a
few skeletal points tied to their medial-ball contacts).  The eigenvectors
[1, q2, q3, q4] are mapped onto the handle targets by a least-squares 3 x 4
affine fit.  An optional local/global refinement (beyond the paper) then
makes the result as rigid as ARAP, starting from the spectral solution.

Everything here is pure: arrays in, arrays out.  Coordinates are scaled so
that the bounding-box diagonal is 1 before anything is built, so tolerances
and reported errors are relative to the diagonal.

This module holds the driver: the input checks and the three steps the
stages of ``sake deform`` checkpoint (:func:`deform_neighborhoods`,
:func:`deform_spectral`, :func:`deform_refine`).  The parts live beside it:
:mod:`.neighborhoods`, :mod:`.poles`, :mod:`.multilaplacian` (Q),
:mod:`.solve` (eigenvectors and affine fit), :mod:`.refine`,
:mod:`.metrics` and :mod:`.mesh`.
"""

import time

import numpy as np

from ..errors import DataError
from ..graph import COORDINATE_HIGH
from ..solve import default_shift, factorize_shifted
from .mesh import point_normals, vertex_normals
from .multilaplacian import deformation_q
from .neighborhoods import check_connected, knn_neighborhoods, ragged, ring_neighborhoods
from .options import ANIMATION_REFINE, SINGLE_POSE_REFINE, check_options
from .options import OPTIONS as _OPTIONS
from .poles import inside_poles, pole_neighborhoods
from .refine import ANDERSON_DEPTH, Refiner, refine_pairs, truss_pairs
from .solve import affine_fit, lowest_block

#: default number of nearest neighbours of each point (paper §2.2: k = 4d, K in [k, 8k])
DEFAULT_K = 12
#: fewest handle points: with 4 or fewer the 3 x 4 affine fit interpolates any eigenvectors exactly and
#: the multi-Laplacians H_h have (almost) trivial kernels (§4.3), so the result is not controlled
MIN_HANDLES = 5
#: every deformation option and its default (the rows of :mod:`.options`)
DEFAULT_OPTIONS = {o.name: o.default for o in _OPTIONS}
#: largest coordinate of a vertex or a target (the deform config's bound, that of the embedding's inputs): the
#: products of the neighborhoods' fits overflow float64 beyond it (1e300 ended in a numba SystemError)
MAX_COORDINATE = COORDINATE_HIGH


# ---------------------------------------------------------------------------
# small helpers
# ---------------------------------------------------------------------------


def normalize(X):
    """Centre of the bounding box and its diagonal: X_n = (X - centre) / diag.

    Returns
    -------
    centre : (3,), diag : float
    """
    lo, hi = X.min(axis=0), X.max(axis=0)
    diag = float(np.linalg.norm(hi - lo))
    return (lo + hi) / 2.0, (diag if diag > 0 else 1.0)


def rotation_matrix(axis, angle_deg):
    """3 x 3 rotation by ``angle_deg`` degrees about ``axis`` (right-hand rule)."""
    axis = np.asarray(axis, float)
    axis = axis / np.linalg.norm(axis)
    t = np.deg2rad(angle_deg)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * K @ K


def rigid_motion(X, axis=(0, 0, 1), angle=0.0, center=(0, 0, 0), translate=(0, 0, 0)):
    """Rotate X (c, 3) by ``angle`` degrees about ``axis`` through ``center``, then translate."""
    R = rotation_matrix(axis, angle)
    c = np.asarray(center, float)
    return (X - c) @ R.T + c + np.asarray(translate, float)


# ---------------------------------------------------------------------------
# the whole deformation
# ---------------------------------------------------------------------------


def real_coordinates(values, what):
    """``values`` as a float64 array; DataError for complex, object or other non-numeric values (the deform
    config's wording), which ``np.asarray(..., float64)`` would convert silently (dropping an imaginary part)
    or with NumPy's own message."""
    A = np.asarray(values)
    if np.iscomplexobj(A):
        raise DataError(f"{what} must be real numbers, got complex values (dtype {A.dtype}); give the real coordinates")
    if A.dtype == object or not np.issubdtype(A.dtype, np.number):
        raise DataError(f"{what} must be real numbers, got dtype {A.dtype}; give a float array")
    return A.astype(np.float64, copy=False)


def check_magnitude(A, what):
    """DataError when coordinates exceed :data:`MAX_COORDINATE` (the deform config's wording)."""
    largest = float(np.abs(A).max()) if A.size else 0.0
    if largest > MAX_COORDINATE:
        raise DataError(
            f"{what} reach {largest:.3g}; coordinates must be at most {MAX_COORDINATE:.0e} "
            f"(rescale them, e.g. divide by {largest:.0e})"
        )


def check_geometry(vertices, handle_indices, faces=None):
    """Validate the rest geometry and the handle vertices; raise DataError with a fix otherwise.

    Returns
    -------
    X (n, 3) float64, handles (h,) int64, faces (f, 3) int64 or None
    """
    X = real_coordinates(vertices, "vertices")
    if X.ndim != 2 or X.shape[1] != 3:
        raise DataError(f"vertices must be an (n, 3) array of 3D points, got shape {X.shape}")
    n = X.shape[0]
    bad = ~np.isfinite(X).all(axis=1)
    if np.any(bad):
        raise DataError(
            f"{int(bad.sum())} vertices have NaN or infinite coordinates (first: vertex "
            f"{int(np.flatnonzero(bad)[0])}); repair or remove them"
        )
    check_magnitude(X, "vertices")
    H = np.asarray(handle_indices)
    if H.ndim != 1 or (H.size and not np.issubdtype(H.dtype, np.integer)):
        raise DataError("handle indices must be a 1-D array of integer vertex indices")
    H = H.astype(np.int64)
    out = (H < 0) | (H >= n)
    if np.any(out):
        raise DataError(
            f"handle index {int(H[out][0])} is out of range: the input has {n} vertices (indices 0..{n - 1})"
        )
    if np.unique(H).size != H.size:
        raise DataError("a vertex is listed twice among the handles; give each handle vertex once")
    if H.size < MIN_HANDLES:
        raise DataError(
            f"{H.size} handle vertices are too few: the 3 x 4 affine map of §4.2 would fit them exactly "
            f"whatever the rest does; give at least {MIN_HANDLES} handle vertices, not all in one plane "
            f"(a handle is usually a region: a box or a sphere)"
        )
    rest = X[H] - X[H].mean(axis=0)
    s = np.linalg.svd(rest, compute_uv=False)
    if s[-1] <= 1e-9 * max(s[0], 1e-300):
        raise DataError(
            "the handle vertices all lie in one plane (or on a line), so the deformation across "
            "it is undetermined; add a handle vertex off that plane"
        )
    F = None
    if faces is not None:
        F = np.asarray(faces)
        if F.ndim != 2 or F.shape[1] != 3:
            raise DataError(
                f"faces must be an (f, 3) array of triangles, got shape {F.shape}; triangulate polygons first"
            )
        if F.size and not np.issubdtype(F.dtype, np.integer):
            raise DataError("faces must hold integer vertex indices")
        F = F.astype(np.int64)
        wrong = (F < 0) | (F >= n)
        if np.any(wrong):
            f = int(np.flatnonzero(wrong.any(axis=1))[0])
            raise DataError(f"face {f} uses vertex index {int(F[wrong][0])}, out of range for {n} vertices")
    if n < 8:
        raise DataError(f"{n} points are too few to deform; give at least 8")
    return X, H, F


def check_targets(handle_targets, h):
    """Validate the (h, 3) handle targets; raise DataError otherwise. Returns them as float64."""
    T = real_coordinates(handle_targets, "handle targets")
    if T.shape != (h, 3):
        raise DataError(f"handle targets must be ({h}, 3), one 3D target per handle, got {T.shape}")
    if not np.isfinite(T).all():
        raise DataError("handle targets contain NaN or infinite values")
    check_magnitude(T, "handle targets")
    return T


def check_inputs(vertices, handle_indices, handle_targets, faces=None):
    """Validate the inputs of :func:`deform` (:func:`check_geometry`, :func:`check_targets`).

    Returns
    -------
    X (n, 3) float64, handles (h,) int64, targets (h, 3) float64, faces (f, 3) int64 or None
    """
    H = np.asarray(handle_indices)
    if H.ndim == 1:
        check_targets(handle_targets, H.size)
    X, H, F = check_geometry(vertices, H, faces)
    return X, H, check_targets(handle_targets, H.size), F


def deform(
    vertices,
    handle_indices,
    handle_targets,
    faces=None,
    K=None,
    rings=None,
    poles=0,
    w_H=5.0,
    w_c=1.0,
    w_v=1.0,
    w_b=0.0,
    refine=0,
    seed=0,
    tol=1e-10,
    return_info=False,
):
    """Deform a mesh or point set so that the handles reach their targets (paper §4).

    One pose of a :class:`Deformer` (its spectral start): for a sequence of poses
    make a :class:`Deformer` and call its ``update``.

    Parameters
    ----------
    vertices : (n, 3) rest positions
    handle_indices : (h,) int, the handle vertices (h >= 5, not coplanar)
    handle_targets : (h, 3) their target positions
    faces : (f, 3) int, optional triangle mesh (used by ``rings``, ``poles`` and ``refine``)
    K : int >= 4, nearest neighbours of each point (default 12); ignored with ``rings``
    rings : int >= 1, optional, use the vertices within this many mesh rings instead
    poles : int >= 0, number of inside poles to add for volume rigidity (0 = none); a point set must sample a
        closed surface (its normals are estimated and oriented)
    w_H, w_c, w_v : positive weights of Eq. (2)
    w_b : float >= 0, bending stiffness of the refinement (:class:`sakecli.core.deform.refine.Refiner`)
    refine : int >= 0, local/global rigidity iterations after the spectral solve (default, and None: 0, the
        paper's spectral result; refinement is beyond the paper: 10 iterations bring the bunny's edge-length
        RMS from 0.046 to 0.021, ARAP-10's, at about a third more time, benchmarks/deform_compare.md)
    seed : int >= 0, seed of the eigensolver's random start vectors
    tol : positive float, eigensolver residual tolerance
    return_info : bool, also return a dict of diagnostics

    The options are checked by the rows of :mod:`sakecli.core.deform.options` (the deform config's rules).

    Returns
    -------
    Z : (n, 3) deformed positions; with ``return_info`` also a dict with
    ``poles`` (m, 3) deformed pole positions (``rest_poles``, ``pole_radii`` their rest state;
    m < ``poles`` when fewer poles pass the filters), ``eigenvalues`` (4,) of Q (constant first;
    coordinates scaled to a unit diagonal), ``handle_residual`` (h,) (relative to the bounding-box
    diagonal; after refinement when refining, ``spectral_handle_residual`` before), ``spectral``
    (n, 3) the result before refinement, ``affine`` (3, 4) the fitted map A (spectral z = A [1, q]),
    ``timings`` (seconds per phase), and the eigensolver's iterations and residual.
    """
    refine = SINGLE_POSE_REFINE if refine is None else refine
    options = check_options(
        K=K, rings=rings, poles=poles, w_H=w_H, w_c=w_c, w_v=w_v, w_b=w_b, refine=refine, seed=seed, tol=tol
    )
    X, H, T, F = check_inputs(vertices, handle_indices, handle_targets, faces)
    deformer = Deformer(X, H, F, **options)
    Z = deformer.update(T, start="spectral")
    return (Z, deformer.info) if return_info else Z


#: CHOLMOD's fill-reducing ordering of Q - sigma I: AMD, whose analysis of the bunny's Q (10,002 points, 455,054
#: nonzeros) took 0.03-0.07 s against METIS's 0.23-0.32 s for 2% more fill, the larger part of one pose's
#: factorization (benchmarks/results/deform_motions_notes.md)
Q_ORDERING = "amd"

#: a frame whose handles move farther than this (of the bounding-box diagonal) from the previous pose starts
#: from the spectral solution; a nearer one from the previous pose (start="auto" of :meth:`Deformer.update`)
WARM_JUMP = 0.1
#: a frame from scratch, the first update of a :class:`Deformer` (from the rest shape) or a jump farther than
#: :data:`WARM_JUMP`, runs this many times ``refine`` iterations (start="auto"): its start is far from its pose,
#: where the next frames start one small step from theirs (benchmarks/results/deform_motions_notes.md)
FROM_SCRATCH_REFINE = 5
#: a warm-started frame whose surface energy still falls by more than this share over two iterations after
#: ``refine`` iterations goes on, up to FROM_SCRATCH_REFINE times ``refine`` in all (a frame a larger step from the
#: one before: a random walk's large step)
STILL_FALLING = 0.1


class Deformer:
    """A reusable deformation: the setup once, then one cheap ``update(targets)`` per pose.

    The setup does what does not depend on the targets: the input checks, the
    neighborhoods and inside poles (:func:`deform_neighborhoods`) and, on the
    first refinement, the refinement's pairs, weights and factorization
    (:class:`sakecli.core.deform.refine.Refiner`).  ``update`` starts either from the
    spectral solution of the new targets (Q of Eq. 2 with their handle term,
    its factorization, the eigenvectors and the affine fit, then ``refine``
    plain iterations: what :func:`deform` returns; from the second spectral
    update on, the rest part of Q, the handles' neighborhoods and the
    factorization's symbolic analysis are kept), or from the previous pose
    with the handles moved to the new targets, followed by ``refine``
    Anderson-accelerated local/global iterations (no Q at all: the handle
    term is what changes with the targets).  A warm-started pose depends on
    the poses before it, as warm-started ARAP does.

    The defaults are the animation mode: ``refine`` defaults to
    :data:`~sakecli.core.deform.options.ANIMATION_REFINE` iterations per
    update, so ``update`` starts from the previous pose, moved on along
    its last change as far as the handles repeat it; the first update and
    a jump farther than :data:`WARM_JUMP` (solved from the previous pose
    and from the spectral solution, the lower energy kept) run
    :data:`FROM_SCRATCH_REFINE` times as many iterations, and a frame
    whose energy still falls fast after ``refine`` iterations goes on
    (:data:`STILL_FALLING`).  :func:`deform` (one pose, nothing before
    it) defaults to no refinement instead: its result is the paper's
    spectral solution, and a pose from scratch needs many more iterations
    than a small step from the previous pose does.

    Parameters
    ----------
    vertices : (n, 3), handle_indices : (h,), faces : (f, 3) optional
    **options : the options of :func:`deform` (K, rings, poles, w_H, w_c, w_v, w_b, refine, seed, tol);
        ``refine`` (None or left out: ANIMATION_REFINE) counts the iterations of every update

    Attributes
    ----------
    pose : (n + m, 3) the current pose in the normalized frame (samples, then poles); the rest shape
        before the first update; may be set to resume a sequence
    frames : int, updates so far (the first, from the rest shape, runs :data:`FROM_SCRATCH_REFINE` times
        ``refine`` iterations); set it with ``pose`` to resume a sequence
    info : dict, the diagnostics of the last update (those of :func:`deform`'s ``return_info``; a
        warm-started pose has no spectral entries and ``start`` = 'previous')
    """

    def __init__(self, vertices, handle_indices, faces=None, **options):
        opts = _animation_options(options)
        X, H, F = check_geometry(vertices, handle_indices, faces)
        rest = deform_neighborhoods(X, F, opts["K"], opts["rings"], opts["poles"], opts["seed"])
        self._setup(rest, H, F, opts)

    @classmethod
    def from_rest(cls, rest, handle_indices, faces=None, **options):
        """A Deformer over the result of :func:`deform_neighborhoods` (the inputs already checked)."""
        self = cls.__new__(cls)
        self._setup(rest, np.asarray(handle_indices, np.int64), faces, _animation_options(options))
        return self

    def _setup(self, rest, H, F, opts):
        self.rest, self.handles, self.faces, self.options = rest, H, F, opts
        self.pose = rest["P"].copy()
        self.frames = 0
        self.info = None
        self._refiner = None
        self._spectral_cache = {}
        self._spectral_updates = 0
        self._before = None  # (the pose before the last update, the pose it gave)

    @property
    def refiner(self):
        """The refinement's :class:`~sakecli.core.deform.refine.Refiner`, made on first use."""
        if self._refiner is None:
            t0 = time.perf_counter()
            self._refiner = make_refiner(self.rest, self.faces, self.handles, self.options["w_v"], self.options["w_b"])
            self.setup_seconds = time.perf_counter() - t0
        return self._refiner

    def start_for(self, targets):
        """'spectral' or 'previous': where ``update(targets, start='auto')`` starts."""
        if not self.options["refine"]:
            return "spectral"
        jump = np.linalg.norm(_unit_frame(self.rest, targets) - self.pose[self.handles], axis=1).max()
        return "previous" if jump <= WARM_JUMP else "spectral"

    def update(self, targets, start="auto"):
        """The next pose: the handles at ``targets`` (h, 3), in the input's coordinates.

        Parameters
        ----------
        targets : (h, 3)
        start : {'auto', 'spectral', 'previous'}
            'spectral': the spectral solution of these targets, then ``refine`` iterations (:func:`deform`);
            'previous': the previous pose, then ``refine`` accelerated iterations (needs refine > 0);
            'auto': without refinement 'spectral'; else 'previous' when no handle moves farther than
            :data:`WARM_JUMP` of the diagonal, else both starts, keeping the refined pose of the lower surface
            energy (``info['start']`` says which; ``info['start_energies']`` both); the first update and a jump
            run :data:`FROM_SCRATCH_REFINE` times ``refine`` iterations.

        Returns
        -------
        Z : (n, 3)
        """
        T = check_targets(targets, self.handles.size)
        if start not in ("auto", "spectral", "previous"):
            raise DataError(f"start must be auto, spectral or previous, got {start!r}")
        o = self.options
        iterations = o["refine"]
        if start == "auto":
            start = self.start_for(T)
            if iterations and (self.frames == 0 or start == "spectral"):
                iterations *= FROM_SCRATCH_REFINE
            if iterations and start == "spectral":
                start = "lower energy"
        if start == "previous" and not iterations:
            raise DataError("start='previous' needs refine > 0: without refinement every pose is the spectral solution")
        if start == "previous":
            final, self.info = self._from_previous(T, iterations)
        elif start == "spectral":
            final, self.info = self._from_spectral(T, iterations)
        else:
            # a jump: the spectral start suits a pose far from the previous one (a large turn of a handle), the
            # previous pose a large move it can follow (ARAP's warm start); the refined pose of lower energy wins
            warm, spectral = self._from_previous(T, iterations), self._from_spectral(T, iterations)
            energies = [self.refiner.energy(c[0]["positions"]) for c in (warm, spectral)]
            final, self.info = warm if energies[0] <= energies[1] else spectral
            self.info["start_energies"] = {"previous": energies[0], "spectral": energies[1]}
        self._before = (self.pose, final["positions"])
        self.pose = final["positions"]
        self.frames += 1
        return in_input_frame(self.rest, self.pose)

    def _from_previous(self, T, iterations):
        """The previous pose with the handles at ``T``, then ``iterations`` accelerated iterations: (final, info)."""
        t0 = time.perf_counter()
        Tn = _unit_frame(self.rest, T)
        more = (FROM_SCRATCH_REFINE - 1) * self.options["refine"] if self.options["refine"] == iterations else 0
        start, alpha = self._predicted(Tn)
        positions = self.refiner.run(start, Tn, iterations, anderson=ANDERSON_DEPTH, more=more, until=STILL_FALLING)
        iterations = self.refiner.last_iterations
        final = {
            "positions": positions,
            "handle_residual": np.linalg.norm(positions[self.handles] - Tn, axis=1),
            "refined": True,
            "seconds": time.perf_counter() - t0,
        }
        return final, {**warm_info(self.rest, final), "iterations": iterations, "extrapolation": alpha}

    def _predicted(self, Tn):
        """The start of a warm frame: the previous pose moved on by the share of its last change that the
        handles repeat (alpha = the handles' new step projected on their last one, within [0, 1]): a steady
        motion (a twist, a bend) continues, a new direction (a random walk) starts from the previous pose.

        Returns (start, alpha)."""
        before = self._before
        if before is None or before[1] is not self.pose:  # no earlier pose, or ``pose`` was set since
            return self.pose, 0.0
        last = self.pose - before[0]
        step_last = last[self.handles]
        step_now = Tn - self.pose[self.handles]
        norm = float(np.sum(step_last * step_last))
        if norm <= 0.0:
            return self.pose, 0.0
        alpha = min(max(float(np.sum(step_now * step_last)) / norm, 0.0), 1.0)
        return (self.pose + alpha * last if alpha > 0.0 else self.pose), alpha

    def resume(self, poses):
        """Go on from the last of ``poses`` (k, n + m, 3), the poses of the first k frames of a sequence (their
        :attr:`pose` values): the next update is the one an uninterrupted sequence makes next."""
        poses = np.asarray(poses, np.float64)
        self.pose, self.frames = poses[-1].copy(), len(poses)
        self._before = (poses[-2].copy(), self.pose) if len(poses) > 1 else None

    def _from_spectral(self, T, iterations):
        """The spectral solution of ``T``, then ``iterations`` plain iterations (:func:`deform`): (final, info)."""
        o, rest = self.options, self.rest
        # the first spectral pose in one pass (what deform returns); the next ones keep their rest part
        cache = self._spectral_cache if self._spectral_updates else None
        spectral = deform_spectral(
            rest, self.handles, T, o["w_H"], o["w_c"], o["w_v"], o["seed"], o["tol"], cache=cache
        )
        self._spectral_updates += 1
        final = deform_refine(
            rest,
            spectral,
            self.faces,
            self.handles,
            T,
            iterations,
            o["w_v"],
            o["w_b"],
            refiner=self.refiner if iterations else None,
        )
        return final, {**deform_info(rest, spectral, final), "start": "spectral", "iterations": iterations}


def _animation_options(options):
    """The checked options of a :class:`Deformer`: the defaults, ``refine`` :data:`ANIMATION_REFINE` unless given."""
    opts = check_options(**{**DEFAULT_OPTIONS, **_known(options)})
    if opts["refine"] is None:
        opts["refine"] = ANIMATION_REFINE
    return opts


def _known(options):
    """Refuse keywords that are not deformation options (TypeError, as Python does)."""
    unknown = sorted(set(options) - set(DEFAULT_OPTIONS))
    if unknown:
        raise TypeError(f"unknown deformation option {unknown[0]!r}; the options are {', '.join(DEFAULT_OPTIONS)}")
    return options


def _unit_frame(rest, points):
    """Points in the normalized frame of :func:`deform_neighborhoods` (centre 0, unit bounding-box diagonal)."""
    return (points - rest["centre"]) / rest["diag"]


def in_input_frame(rest, positions):
    """The samples' rows of normalized positions (samples, then poles), in the input's coordinates."""
    return positions[: rest["nb_ptr"].size - 1] * rest["diag"] + rest["centre"]


def deform_neighborhoods(X, faces=None, K=None, rings=None, poles=0, seed=0):
    """First step of :func:`deform`: the rest shape's neighborhoods and inside poles (no handles needed).

    Parameters are those of :func:`deform` (X and faces checked by :func:`check_inputs`).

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
    if rings is not None:
        if faces is None:
            raise DataError("neighborhoods by mesh rings need faces; give faces or use K nearest neighbours")
        surface = ring_neighborhoods(n, faces, int(rings))
    else:
        K = DEFAULT_K if K is None else int(K)  # K >= 4 and rings >= 1: checked with the options
        if K >= n:
            raise DataError(f"K = {K} nearest neighbours needs more than {K} points; the input has {n}")
        surface = knn_neighborhoods(Xn, K)
    check_connected(n, *surface, f"{K} nearest neighbours" if rings is None else f"{int(rings)} mesh rings")
    P, pole_nb, pole_radii = Xn, [], np.zeros(0)
    if poles:
        # a mesh gives outward normals and a winding-number inside test; a point set, oriented PCA normals
        normals = vertex_normals(Xn, faces) if faces is not None else point_normals(Xn)
        pts, pole_radii, contacts = inside_poles(Xn, normals, int(poles), faces=faces, seed=seed)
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


def _pole_lists(rest):
    """The poles' neighborhoods of :func:`deform_neighborhoods` as a list of arrays."""
    ptr, idx = rest["pole_ptr"], rest["pole_idx"]
    return [idx[ptr[p] : ptr[p + 1]] for p in range(ptr.size - 1)]


def deform_spectral(rest, H, T, w_H=5.0, w_c=1.0, w_v=1.0, seed=0, tol=1e-10, cache=None):
    """Second step of :func:`deform`: Q of Eq. (2), its factorization, the eigenvectors and the affine fit.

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
    Tn = _unit_frame(rest, T)
    Q, qinfo = deformation_q(P, (rest["nb_ptr"], rest["nb_idx"]), H, Tn, _pole_lists(rest), w_H, w_c, w_v, cache)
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
    values, vectors, sinfo = lowest_block(Q, 3, P, seed=seed, tol=tol, solve=solve)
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


def make_refiner(rest, faces, H, w_v=1.0, w_b=0.0):
    """The :class:`~sakecli.core.deform.refine.Refiner` of a rest shape: its pairs (mesh edges or neighborhoods) and
    the poles' trusses (pole -> skeletal neighbours and contacts, weighted ``w_v`` x the mean pair weight)."""
    P = rest["P"]
    n = rest["nb_ptr"].size - 1
    pairs, wts = refine_pairs(P[:n], faces, rest["nb_ptr"], rest["nb_idx"])
    pole_nb = _pole_lists(rest)
    if pole_nb:
        tp, tw = truss_pairs(pole_nb, w_v * float(np.mean(wts)))
        pairs, wts = np.r_[pairs, tp], np.r_[wts, tw]
    return Refiner(P, pairs, wts, H, bending=w_b)


def deform_refine(rest, spectral, faces, H, T, refine=0, w_v=1.0, w_b=0.0, refiner=None):
    """Last step of :func:`deform`: ``refine`` rigidity iterations from the spectral result (none: a copy).

    ``refiner`` is the :func:`make_refiner` of these arguments when the caller keeps one.

    Returns
    -------
    dict with positions (n + m, 3) normalized, handle_residual (h,) normalized, refined (bool), seconds
    """
    if not refine:
        return {
            "positions": spectral["positions"],
            "handle_residual": spectral["handle_residual"],
            "refined": False,
            "seconds": 0.0,
        }
    t0 = time.perf_counter()
    Tn = _unit_frame(rest, T)
    ref = refiner if refiner is not None else make_refiner(rest, faces, H, w_v, w_b)
    Zr = ref.run(spectral["positions"], Tn, int(refine))
    return {
        "positions": Zr,
        "handle_residual": np.linalg.norm(Zr[H] - Tn, axis=1),
        "refined": True,
        "seconds": time.perf_counter() - t0,
    }


def deform_info(rest, spectral, final):
    """The diagnostics dict of :func:`deform` (``return_info``) from its three steps, in the input's frame."""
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
