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

This module holds the chain that every front end runs: :class:`Deformer` (a
sequence of poses over the three steps of :mod:`.steps`), :func:`deform_pose`
(one pose) and :func:`finish_pose` (the last step of one pose, which ``sake
deform`` checkpoints apart).  It knows no option table: it receives the
options as one object of checked values (``sakecli.params.DeformOptions``,
made by :func:`sakecli.deform`, :class:`sakecli.Deformer` and the deform
config from the rows of ``sakecli/params.py``).  The parts live beside it:
:mod:`.inputs` (the checks and rigid motions), :mod:`.steps`,
:mod:`.neighborhoods`, :mod:`.poles`, :mod:`.multilaplacian` (Q),
:mod:`.solve` (eigenvectors and affine fit), :mod:`.refine`, :mod:`.metrics`
and :mod:`.mesh`.
"""

import dataclasses
import time

import numpy as np

from ..errors import DataError
from . import steps
from .inputs import check_targets
from .refine import ANDERSON_DEPTH
from .steps import deform_info, in_input_frame, unit_frame, warm_info

#: refinement iterations per frame of a sequence (a :class:`sakecli.Deformer`'s ``update``, a config's ``frames``)
#: when ``refine`` is not given: Anderson-accelerated from the previous frame, chosen by the motion suite
#: (benchmarks/bench_deform_motions.py) as the largest budget whose median frame is no slower than warm libigl
#: ARAP-10 on every motion and shape of the suite
ANIMATION_REFINE = 10
#: refinement iterations of one pose (:func:`sakecli.deform`, a config without ``frames``) when ``refine`` is not
#: given: none, the spectral solution of the paper
SINGLE_POSE_REFINE = 0


def pose_iterations(options):
    """The refinement iterations of one pose: ``options.refine``, None: :data:`SINGLE_POSE_REFINE`."""
    return SINGLE_POSE_REFINE if options.refine is None else options.refine


def deform_pose(X, H, T, faces, options):
    """One pose from the rest shape (what :func:`sakecli.deform` returns): the spectral solution of the targets,
    then :func:`pose_iterations` refinement iterations.

    Parameters
    ----------
    X, H, T, faces : checked by :func:`~sakecli.core.deform.inputs.check_inputs`
    options : the deformation's options (``sakecli.params.DeformOptions``), checked

    Returns
    -------
    (Z, info): the deformed positions (n, 3) and the diagnostics of :func:`sakecli.deform`'s ``return_info``
    """
    options = dataclasses.replace(options, refine=pose_iterations(options))
    deformer = Deformer(steps.deform_neighborhoods(X, faces, options), H, faces, options)
    Z = deformer.update(T, start="spectral")
    return Z, deformer.info


def finish_pose(rest, spectral, faces, H, T, iterations, options, refiner=None):
    """The last step of a pose from its spectral solution (:func:`~.steps.deform_refine`) and the pose's
    diagnostics (:func:`~.steps.deform_info`): (final, info).  ``refiner`` is the caller's
    :func:`~.steps.make_refiner` of these arguments, when it keeps one."""
    final = steps.deform_refine(rest, spectral, faces, H, T, iterations, options, refiner=refiner)
    return final, deform_info(rest, spectral, final)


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
    """The chain of a sequence of poses: the setup once, then one ``update(targets)`` per pose.

    What it does, and its attributes ``pose``, ``frames`` and ``info``, is what :class:`sakecli.Deformer` (the
    API over it, which checks the inputs and the options and makes the rest shape) documents.

    Parameters
    ----------
    rest : dict, the first step's result (:func:`~.steps.deform_neighborhoods`)
    handle_indices : (h,) int
    faces : (f, 3) int or None
    options : the deformation's options (``sakecli.params.DeformOptions``), checked; ``refine`` None:
        :data:`ANIMATION_REFINE` iterations per update (``options`` keeps the resolved value)
    """

    def __init__(self, rest, handle_indices, faces, options):
        if options.refine is None:
            options = dataclasses.replace(options, refine=ANIMATION_REFINE)
        self.rest, self.handles, self.faces, self.options = rest, np.asarray(handle_indices, np.int64), faces, options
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
            self._refiner = steps.make_refiner(self.rest, self.faces, self.handles, self.options)
            self.setup_seconds = time.perf_counter() - t0
        return self._refiner

    def start_for(self, targets):
        """'spectral' or 'previous': where ``update(targets, start='auto')`` starts."""
        if not self.options.refine:
            return "spectral"
        jump = np.linalg.norm(unit_frame(self.rest, targets) - self.pose[self.handles], axis=1).max()
        return "previous" if jump <= WARM_JUMP else "spectral"

    def update(self, targets, start="auto"):
        """The next pose: the handles at ``targets`` (h, 3), in the input's coordinates.

        Parameters
        ----------
        targets : (h, 3)
        start : {'auto', 'spectral', 'previous'}
            'spectral': the spectral solution of these targets, then ``refine`` iterations (:func:`sakecli.deform`);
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
        iterations = self.options.refine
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
        refine = self.options.refine
        more = (FROM_SCRATCH_REFINE - 1) * refine if refine == iterations else 0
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
        """The spectral solution of ``T``, then ``iterations`` plain iterations (:func:`deform_pose`): (final, info)."""
        o, rest = self.options, self.rest
        # the first spectral pose in one pass (what deform returns); the next ones keep their rest part
        cache = self._spectral_cache if self._spectral_updates else None
        spectral = steps.deform_spectral(rest, self.handles, T, o, cache=cache)
        self._spectral_updates += 1
        refiner = self.refiner if iterations else None
        final, info = finish_pose(rest, spectral, self.faces, self.handles, T, iterations, o, refiner=refiner)
        return final, {**info, "start": "spectral", "iterations": iterations}
