"""The optional parts of sakecli and the libraries they need (the extras of ``pyproject.toml``).

The core install (``pip install sakecli``) embeds and deforms point sets from
Python and runs every stage of ``sake run``; each extra adds one feature:

========  =============================  =============================================
extra     libraries                      feature
========  =============================  =============================================
dask      dask, distributed, zarr        ``engine.kind: dask``; Zarr input data
view      plotly                         ``sake view``, :func:`sakecli.view`
plot      matplotlib                     ``sake plot``
mesh      trimesh                        mesh files (OBJ, OFF, PLY) in ``sake deform``
========  =============================  =============================================

A feature whose extra is missing raises :class:`MissingExtraError` (an
``ImportError`` and a :class:`~sakecli.errors.SakeError`: exit code 2 on the
command line) whose message ends with the exact ``pip install`` line.
"""

import importlib

from .errors import SakeError

#: extra -> the distributions it installs (as pyproject.toml lists them)
EXTRAS = {
    "dask": ("dask", "distributed", "zarr"),
    "view": ("plotly",),
    "plot": ("matplotlib",),
    "mesh": ("trimesh",),
}


class MissingExtraError(SakeError, ImportError):
    """A feature's optional library is not installed; the message names the ``pip install`` line."""


def install_line(extra):
    """The command that installs ``extra``: ``pip install "sakecli[extra]"``."""
    return f'pip install "sakecli[{extra}]"'


def require(module, extra, feature):
    """Import ``module`` (a dotted name) for ``feature``, or say which extra brings it.

    Parameters
    ----------
    module : str
        e.g. ``"plotly.graph_objects"``
    extra : str
        a key of :data:`EXTRAS`
    feature : str
        what needs it, in the user's words (``"sake view"``)

    Returns
    -------
    the imported module

    Raises
    ------
    MissingExtraError
        when the module (or a library it needs) cannot be imported
    """
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        missing = getattr(exc, "name", None) or module.split(".")[0]
        raise MissingExtraError(
            f"{feature} needs {missing.split('.')[0]}, which is not installed: {install_line(extra)}"
        ) from exc
