"""The deformation's API: :func:`sakecli.deform` (one pose) and :class:`sakecli.Deformer` (a sequence of poses).

The front end of the deformation chain (:mod:`sakecli.core.deform.deformer`), as the estimator is the
embedding's: it checks the inputs and the options, the options by the rows of ``sakecli/params.py``
(:data:`sakecli.params.DEFORM_PARAMS`, the deform config's rules), and hands the core a
:class:`sakecli.params.DeformOptions`.  ``sake deform`` runs the same chain from a config
(:mod:`sakecli.run.deform`).
"""

from . import params
from .core.deform import deformer as chain
from .core.deform import steps
from .core.deform.inputs import check_geometry, check_inputs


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

    The options are checked by the rows of :data:`sakecli.params.DEFORM_PARAMS` (the deform config's rules).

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
    given = dict(K=K, rings=rings, poles=poles, w_H=w_H, w_c=w_c, w_v=w_v, w_b=w_b, refine=refine, seed=seed, tol=tol)
    options = params.deform_options(given)
    X, H, T, F = check_inputs(vertices, handle_indices, handle_targets, faces)
    Z, info = chain.deform_pose(X, H, T, F, options)
    return (Z, info) if return_info else Z


class Deformer(chain.Deformer):
    """A reusable deformation: the setup once, then one cheap ``update(targets)`` per pose.

    The setup does what does not depend on the targets: the input checks, the
    neighborhoods and inside poles (:func:`~sakecli.core.deform.steps.deform_neighborhoods`)
    and, on the first refinement, the refinement's pairs, weights and factorization
    (:class:`sakecli.core.deform.refine.Refiner`).  ``update`` starts either from the
    spectral solution of the new targets (Q of Eq. 2 with their handle term,
    its factorization, the eigenvectors and the affine fit, then ``refine``
    plain iterations: what :func:`sakecli.deform` returns; from the second spectral
    update on, the rest part of Q, the handles' neighborhoods and the
    factorization's symbolic analysis are kept), or from the previous pose
    with the handles moved to the new targets, followed by ``refine``
    Anderson-accelerated local/global iterations (no Q at all: the handle
    term is what changes with the targets).  A warm-started pose depends on
    the poses before it, as warm-started ARAP does.

    The defaults are the animation mode: ``refine`` defaults to
    :data:`~sakecli.core.deform.deformer.ANIMATION_REFINE` iterations per
    update, so ``update`` starts from the previous pose, moved on along
    its last change as far as the handles repeat it; the first update and
    a jump farther than :data:`~sakecli.core.deform.deformer.WARM_JUMP` (solved from the previous pose
    and from the spectral solution, the lower energy kept) run
    :data:`~sakecli.core.deform.deformer.FROM_SCRATCH_REFINE` times as many iterations, and a frame
    whose energy still falls fast after ``refine`` iterations goes on
    (:data:`~sakecli.core.deform.deformer.STILL_FALLING`).  :func:`sakecli.deform` (one pose, nothing before
    it) defaults to no refinement instead: its result is the paper's
    spectral solution, and a pose from scratch needs many more iterations
    than a small step from the previous pose does.

    Parameters
    ----------
    vertices : (n, 3), handle_indices : (h,), faces : (f, 3) optional
    **options : the options of :func:`sakecli.deform` (K, rings, poles, w_H, w_c, w_v, w_b, refine, seed, tol);
        ``refine`` (None or left out: ANIMATION_REFINE) counts the iterations of every update

    Attributes
    ----------
    pose : (n + m, 3) the current pose in the normalized frame (samples, then poles); the rest shape
        before the first update; may be set to resume a sequence
    frames : int, updates so far (the first, from the rest shape, runs
        :data:`~sakecli.core.deform.deformer.FROM_SCRATCH_REFINE` times ``refine`` iterations); set it with
        ``pose`` to resume a sequence
    info : dict, the diagnostics of the last update (those of :func:`sakecli.deform`'s ``return_info``; a
        warm-started pose has no spectral entries and ``start`` = 'previous')
    """

    def __init__(self, vertices, handle_indices, faces=None, **options):
        options = params.deform_options({**params.DEFORM_DEFAULTS, **options})
        X, H, F = check_geometry(vertices, handle_indices, faces)
        super().__init__(steps.deform_neighborhoods(X, F, options), H, F, options)
