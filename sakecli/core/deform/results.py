"""The typed results of the deformation's steps (the artifacts of ``sake deform``): one frozen dataclass a
step, declared as the embedding's are (:mod:`sakecli.core.steps.results`), the schemas generated from them."""

from __future__ import annotations

import numpy as np

from ..steps.results import Result, attr, dataset, result_class


@result_class("deform_neighborhoods")
class DeformNeighborhoodsResult(Result):
    """The rest shape and its neighborhoods (deform_neighborhoods.h5): what every pose starts from."""

    P: np.ndarray = dataset("float", "p 3", "normalized rest positions: the samples, then the inside poles")
    centre: np.ndarray = dataset("float", "3", "the normalization's centre")
    nb_ptr: np.ndarray = dataset("int", "n+1", "the samples' neighborhoods, ragged")
    nb_idx: np.ndarray = dataset("int", "*", "the samples' neighborhoods, ragged")
    pole_ptr: np.ndarray = dataset("int", "poles+1", "the poles' neighborhoods, ragged (global indices)")
    pole_idx: np.ndarray = dataset("int", "*", "the poles' neighborhoods, ragged (global indices)")
    pole_radii: np.ndarray = dataset("float", "poles", "the poles' medial radii (normalized)")
    diag: float = attr("the normalization's bounding-box diagonal")
    seconds: float = attr("time of the step")


@result_class("deform_spectral")
class DeformSpectralResult(Result):
    """The spectral pose of the handles' targets (deform_spectral.h5)."""

    positions: np.ndarray = dataset("float", "p 3", "spectral positions, normalized (samples, then poles)")
    affine: np.ndarray = dataset("float", "3 4", "the fitted affine map, normalized frame")
    eigenvalues: np.ndarray = dataset("float", "3", "the eigenvalues of q2, q3, q4")
    handle_residual: np.ndarray = dataset("float", "h", "distance of each handle to its target, normalized")
    timings: dict = attr("seconds per phase")
    factorization: str = attr("the factorization used")
    diagnostics: dict = attr("sizes of Q and the eigensolver's counts")


@result_class("deform")
class DeformResult(Result):
    """The deformed pose, or the frame sequence, and its measures (deform.h5)."""

    positions: np.ndarray = dataset("float", "n 3", "the deformed positions")
    handle_indices: np.ndarray = dataset("int", "h", "the handle vertices")
    handle_targets: np.ndarray = dataset("float", "h 3", "their targets")
    handle_group: np.ndarray = dataset("int", "h", "the handle group of each")
    handle_residual: np.ndarray = dataset("float", "h", "distance to the target (of the bounding-box diagonal)")
    group_residual: np.ndarray = dataset("float", "g", "the largest of each group")
    eigenvalues: np.ndarray = dataset(
        "float",
        "4",
        "the lowest eigenvalues of Q, the constant's first (a single pose; none with frames)",
        optional=True,
    )
    poles: np.ndarray = dataset("float", "poles 3", "deformed inside poles")
    rest_poles: np.ndarray = dataset("float", "poles 3", "their rest positions")
    spectral_positions: np.ndarray = dataset("float", "n 3", "before the refinement", optional=True)
    spectral_handle_residual: np.ndarray = dataset("float", "h", "before the refinement", optional=True)
    frame_positions: np.ndarray = dataset("float", "frames n 3", "the deformed positions of every frame", optional=True)
    frame_state: np.ndarray = dataset(
        "float",
        "frames p 3",
        "every frame's pose, normalized (samples, then poles): where the next frame starts",
        optional=True,
    )
    frame_targets: np.ndarray = dataset("float", "frames h 3", "the handle targets of every frame", optional=True)
    frame_residual: np.ndarray = dataset(
        "float", "frames", "the largest handle error of each frame (of the diagonal)", optional=True
    )
    frame_seconds: np.ndarray = dataset("float", "frames", "time of each frame's update", optional=True)
    frame_start: np.ndarray = dataset(
        "int", "frames", "1 where a frame started from the spectral solution, 0 from the previous frame", optional=True
    )
    n_vertices: int = attr("vertices")
    n_faces: int = attr("faces (0: a point set)")
    n_handles: int = attr("handles")
    groups: list = attr("handle group names")
    max_handle_residual: float = attr("of handle_residual")
    bbox_diagonal: float = attr("the input's bounding-box diagonal")
    n_poles: int = attr("inside poles")
    eigensolver_iterations: int = attr("block iterations (0 with frames: no single pose is solved)")
    timings: dict = attr("seconds per phase")
    mesh_file: str = attr("the deformed geometry's file name inside output")
    edge_length_rms: float = attr("RMS relative edge-length change (meshes)", optional=True)
    volume_change: float = attr("relative volume change (closed meshes)", optional=True)
    n_frames: int = attr("frames of the sequence", optional=True)
    frame_hashes: list = attr(
        "what each frame depends on (reruns reuse the frames whose hash is unchanged)", optional=True
    )
    frame_files: list = attr("the frames' mesh files, relative to output", optional=True)
    frames_written: list = attr(
        "every frame mesh `sake deform` wrote into output, also of earlier, longer sequences (it may replace them)",
        optional=True,
    )
    frames_ran: int = attr("frames computed by the run that wrote this file (the others were reused)", optional=True)
    frame_edge_length_rms: list = attr("RMS relative edge-length change of each frame (meshes)", optional=True)
    mesh_digests: dict = attr(
        "file name (relative to output) -> digest of the bytes `sake deform` wrote there: the deformed mesh and "
        "every frame mesh of frames_written; a file at such a name is its own only with that digest",
        optional=True,
    )

    @property
    def frames(self):
        """Whether it holds a frame sequence (a config with ``frames``), not a single pose."""
        return self.has("frame_positions")
