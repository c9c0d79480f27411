"""Read and write triangle meshes (OBJ, OFF, PLY) and point sets (.npy, .ply points).

Meshes go through trimesh, loaded without any processing so that vertex
order (hence handle indices) is kept exactly as in the file.  trimesh splits
polygons into triangles silently; deformation needs the user's own triangles,
so faces with more than three corners are refused with the line they are on.
"""

import os

import numpy as np

from ..errors import DataError

MESH_EXTENSIONS = (".obj", ".off", ".ply")


def _first_polygon(path, ext):
    """(line number, corner count) of the first non-triangle face of an ASCII OBJ/OFF file, or None."""
    try:
        with open(path, errors="replace") as fh:
            if ext == ".obj":
                for number, line in enumerate(fh, 1):
                    if line.startswith("f ") or line.startswith("f\t"):
                        corners = len(line.split()) - 1
                        if corners != 3:
                            return number, corners
            elif ext == ".off":
                lines = ((k, line.split("#", 1)[0].split()) for k, line in enumerate(fh, 1))
                lines = ((k, t) for k, t in lines if t)
                _, head = next(lines)
                counts = head[1:4] if head[0].upper().endswith("OFF") else head
                if len(counts) < 2:
                    counts = next(lines)[1]
                n_vertices = int(counts[0])
                for _ in range(n_vertices):
                    next(lines)
                for k, tokens in lines:
                    if int(tokens[0]) != 3:
                        return k, int(tokens[0])
    except (OSError, ValueError, IndexError, StopIteration):
        return None
    return None


def _ply_face_count(path):
    """Number of faces declared by a PLY header (None when unreadable)."""
    try:
        with open(path, "rb") as fh:
            for _ in range(200):
                line = fh.readline().decode("ascii", "replace").strip()
                if line.startswith("element face"):
                    return int(line.split()[2])
                if line == "end_header":
                    return 0
    except (OSError, ValueError, IndexError):
        return None
    return None


def read_geometry(path):
    """Vertices and faces of a mesh, or the points of a point set.

    Parameters
    ----------
    path : str, .obj, .off, .ply (mesh or points) or .npy ((n, 3) array)

    Returns
    -------
    V : (n, 3) float64
    F : (f, 3) int64 triangles, or None for a point set
    """
    if not os.path.isfile(path):
        raise DataError(f"input file '{path}' does not exist")
    ext = os.path.splitext(path)[1].lower()
    if ext == ".npy":
        try:
            V = np.load(path, allow_pickle=False)
        except (OSError, ValueError, EOFError) as exc:
            raise DataError(f"cannot read '{path}' as a NumPy array: {exc}") from None
        V = np.asarray(V)
        if V.ndim != 2 or V.shape[1] != 3 or not np.issubdtype(V.dtype, np.number):
            raise DataError(f"'{path}' must hold an (n, 3) array of points, got shape {V.shape}")
        F = None
    elif ext in MESH_EXTENSIONS:
        V, F = _read_mesh(path, ext)
    else:
        raise DataError(f"'{path}': unsupported input format '{ext}'; use .obj, .off, .ply or .npy")
    if np.iscomplexobj(V):
        raise DataError(f"'{path}' holds complex coordinates; give real (n, 3) points")
    V = np.ascontiguousarray(V, dtype=np.float64)
    bad = ~np.isfinite(V).all(axis=1)
    if np.any(bad):
        raise DataError(
            f"'{path}': {int(bad.sum())} vertices have NaN or infinite coordinates (first: vertex "
            f"{int(np.flatnonzero(bad)[0])}); repair or remove them"
        )
    if V.shape[0] == 0:
        raise DataError(f"'{path}' holds no vertices")
    return V, F


def _trimesh():
    """trimesh, or :class:`~sakecli.extras.MissingExtraError` naming the ``[mesh]`` extra."""
    from ..extras import require

    return require("trimesh", "mesh", "a mesh file (OBJ, OFF, PLY)")


def _read_mesh(path, ext):
    trimesh = _trimesh()

    if ext in (".obj", ".off"):
        poly = _first_polygon(path, ext)
        if poly is not None:
            raise DataError(
                f"'{path}' line {poly[0]}: a face with {poly[1]} corners; deformation needs a "
                f"triangle mesh: triangulate the polygons first (e.g. in MeshLab or Blender)"
            )
    try:
        geom = trimesh.load(path, process=False, maintain_order=True, skip_materials=True)
    except (ValueError, IndexError, KeyError, OSError) as exc:
        msg = str(exc)
        if isinstance(exc, IndexError) or "index" in msg.lower():
            msg = f"a face uses a vertex index out of range ({msg})"
        raise DataError(f"cannot read '{path}': {msg}") from None
    if isinstance(geom, trimesh.Scene):
        geoms = list(geom.geometry.values())
        if len(geoms) != 1:
            raise DataError(f"'{path}' holds {len(geoms)} separate objects; export one mesh")
        geom = geoms[0]
    V = np.asarray(geom.vertices)
    faces = getattr(geom, "faces", None)
    if faces is None or len(faces) == 0:
        return V, None
    F = np.asarray(faces, dtype=np.int64)
    if ext == ".ply":
        declared = _ply_face_count(path)
        if declared is not None and declared and declared != len(F):
            raise DataError(
                f"'{path}' declares {declared} faces but holds {len(F)} triangles once split: it has "
                f"faces with more than 3 corners; triangulate the polygons first"
            )
    wrong = (F < 0) | (F >= len(V))
    if np.any(wrong):
        f = int(np.flatnonzero(wrong.any(axis=1))[0])
        raise DataError(f"'{path}': face {f} uses vertex index {int(F[wrong][0])}, out of range for {len(V)} vertices")
    return V, F


def geometry_bytes(path, V, F=None):
    """The bytes :func:`write_geometry` writes for this geometry at ``path`` (its extension picks the format).

    Parameters
    ----------
    path : str
    V : (n, 3)
    F : (f, 3) int, optional

    Returns
    -------
    bytes
    """
    import io

    ext = os.path.splitext(path)[1].lower()
    if ext == ".npy":
        buffer = io.BytesIO()
        np.save(buffer, np.asarray(V, np.float64))
        return buffer.getvalue()
    if ext in MESH_EXTENSIONS:
        trimesh = _trimesh()
        if F is None:
            if ext != ".ply":
                raise DataError(f"a point set can be written as .ply or .npy, not '{ext}'")
            geom = trimesh.PointCloud(np.asarray(V, np.float64))
        else:
            geom = trimesh.Trimesh(np.asarray(V, np.float64), np.asarray(F, np.int64), process=False)
        data = geom.export(file_type=ext[1:])
        return data.encode() if isinstance(data, str) else data
    raise DataError(f"unsupported output format '{ext}'; use .obj, .off, .ply or .npy")


def write_geometry(path, V, F=None, data=None):
    """Write a mesh (OBJ, OFF, PLY) or a point set (.npy, .ply) with the same vertex order.

    Parameters
    ----------
    path : str
    V : (n, 3)
    F : (f, 3) int, optional
    data : bytes, optional
        What :func:`geometry_bytes` gives for these arguments, when the caller made it already.

    Returns
    -------
    str, the digest of the bytes written (:func:`sakecli.io.digest.bytes_digest`)
    """
    from .digest import bytes_digest
    from .safety import open_temp

    ext = os.path.splitext(path)[1].lower()
    data = geometry_bytes(path, V, F) if data is None else data
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    tmp = None
    try:
        fd, tmp = open_temp(path, ext)
        with open(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except OSError as exc:
        raise DataError(f"cannot write '{path}': {exc.strerror or exc}") from None
    finally:
        if tmp is not None and os.path.lexists(tmp):
            os.remove(tmp)
    return bytes_digest(data)
