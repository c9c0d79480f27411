"""``sake init FOLDER``: a commented example config and the small files it reads, to start from.

The configs are package data (``sakecli/cli/templates``), so a pip install without
the repository has them; the points are a Swiss roll drawn by
:func:`sakecli.data.generators.swiss_roll`, with its ground truth.
"""

import os
import shutil
from importlib import resources

from ..errors import SakeError

#: the example's points: a clean Swiss roll with its ground truth (the config's data.path)
DEMO_POINTS = {"n": 2000, "seed": 0}


def demo_files():
    """{file name: description} of what :func:`write_demo` writes, in order."""
    return {
        "config.yaml": "an embedding config, for sake run",
        "roll.h5": f"{DEMO_POINTS['n']} points of a Swiss roll, X, with their truth U",
        "deform.yaml": "a deformation config, for sake deform",
        "bar.off": "the bar mesh it bends",
    }


def _template(name):
    return resources.files("sakecli.cli").joinpath("templates", name)


def _write_points(path):
    """The Swiss roll of :data:`DEMO_POINTS` into an HDF5 file: X (n, 3) and its truth U (n, 2)."""
    import h5py

    from ..data.generators import swiss_roll

    X, U = swiss_roll(DEMO_POINTS["n"], seed=DEMO_POINTS["seed"])
    tmp = path + ".tmp"
    with h5py.File(tmp, "w") as fh:
        fh.create_dataset("X", data=X)
        fh.create_dataset("U", data=U)
    os.replace(tmp, path)


def write_demo(folder):
    """Write the files of :func:`demo_files` into ``folder`` (made if missing).

    Returns
    -------
    list of str: the paths written

    Raises
    ------
    SakeError
        when ``folder`` is a file, or holds a file of that name already (nothing is written then)
    """
    if os.path.exists(folder) and not os.path.isdir(folder):
        raise SakeError(f"'{folder}' exists and is not a folder; give a new folder's name")
    targets = [os.path.join(folder, name) for name in demo_files()]
    taken = [path for path in targets if os.path.lexists(path)]
    if taken:
        raise SakeError(
            f"{', '.join(repr(p) for p in taken)} already exist{'s' if len(taken) == 1 else ''}; "
            f"sake init writes only new files: give a new folder, or move them away"
        )
    os.makedirs(folder, exist_ok=True)
    written = []
    try:
        for path in targets:
            name = os.path.basename(path)
            if name == "roll.h5":
                _write_points(path)
            elif name == "bar.off":
                with resources.as_file(resources.files("sakecli").joinpath("data", "meshes", name)) as src:
                    shutil.copyfile(src, path)
            else:
                with resources.as_file(_template(name)) as src:
                    shutil.copyfile(src, path)
            written.append(path)
    except BaseException:
        for path in written:  # all or nothing
            os.remove(path)
        raise
    return written
