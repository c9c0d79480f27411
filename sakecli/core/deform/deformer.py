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

This module holds the driver: :func:`deform` (one pose) and :class:`Deformer` (a
sequence of poses).  The parts live beside it: :mod:`.inputs` (the checks and
rigid motions), :mod:`.steps` (the three steps the stages of ``sake deform``
checkpoint), :mod:`.neighborhoods`, :mod:`.poles`, :mod:`.multilaplacian` (Q),
:mod:`.solve` (eigenvectors and affine fit), :mod:`.refine`, :mod:`.metrics`
and :mod:`.mesh`.
"""

import time

import numpy as np

from ..errors import DataError
from . import steps
from .inputs import (
    check_geometry,
    check_inputs,
    check_targets,
)
from .options import ANIMATION_REFINE, SINGLE_POSE_REFINE, check_options
from .options import OPTIONS as _OPTIONS
from .refine import ANDERSON_DEPTH
from .steps import deform_info, in_input_frame, unit_frame, warm_info

#: every deformation option and its default (the rows of :mod:`.options`)
DEFAULT_OPTIONS = {o.name: o.default for o in _OPTIONS}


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
        rest = steps.deform_neighborhoods(X, F, opts["K"], opts["rings"], opts["poles"], opts["seed"])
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
            self._refiner = steps.make_refiner(
                self.rest, self.faces, self.handles, self.options["w_v"], self.options["w_b"]
            )
            self.setup_seconds = time.perf_counter() - t0
        return self._refiner

    def start_for(self, targets):
        """'spectral' or 'previous': where ``update(targets, start='auto')`` starts."""
        if not self.options["refine"]:
            return "spectral"
        jump = np.linalg.norm(unit_frame(self.rest, targets) - self.pose[self.handles], axis=1).max()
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
        Tn = unit_frame(self.rest, T)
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
        spectral = steps.deform_spectral(
            rest, self.handles, T, o["w_H"], o["w_c"], o["w_v"], o["seed"], o["tol"], cache=cache
        )
        self._spectral_updates += 1
        final = steps.deform_refine(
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
