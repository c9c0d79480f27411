"""``sake info``: what this install runs on (as scikit-learn's ``show_versions``).

The versions of sakecli, Python and the libraries (the extras' too, or the
``pip install`` line that brings them), the sparse factorization ``solve.method:
auto`` uses (CHOLMOD or SciPy's SuperLU), the BLAS libraries loaded and their
threads (threadpoolctl), numba's threads and whether its kernels are compiled.
"""

import platform
import sys
from importlib import metadata

from .._version import __version__
from ..extras import EXTRAS, install_line

#: the core's distributions, in the order pyproject.toml lists them
CORE = (
    "numpy",
    "scipy",
    "scikit-learn",
    "numba",
    "llvmlite",
    "click",
    "h5py",
    "PyYAML",
    "imageio",
    "pillow",
    "threadpoolctl",
)


def _version(distribution):
    try:
        return metadata.version(distribution)
    except metadata.PackageNotFoundError:
        return None


def library_versions():
    """[(distribution, version or None, extra or None)] of the core's and the extras' libraries."""
    rows = [(name, _version(name), None) for name in CORE]
    for extra, names in EXTRAS.items():
        rows += [(name, _version(name), extra) for name in names]
    rows.append(("scikit-sparse", _version("scikit-sparse"), None))
    return rows


def sparse_solver():
    """The factorization ``solve.method: auto`` uses here, in words."""
    from ..core.solve import cholmod_available

    if cholmod_available():
        return "CHOLMOD (scikit-sparse)"
    return "SuperLU (scipy; scikit-sparse not importable: `make install-fast` or pip install scikit-sparse)"


def blas_libraries():
    """[(user_api, internal_api, version, threads, path)] of the BLAS/OpenMP libraries numpy and scipy load."""
    import numpy  # noqa: F401
    import scipy.linalg  # noqa: F401
    import scipy.sparse.linalg  # noqa: F401
    from threadpoolctl import threadpool_info

    return [
        (i.get("user_api"), i.get("internal_api"), i.get("version"), i.get("num_threads"), i.get("filepath"))
        for i in threadpool_info()
    ]


def numba_state():
    """{key: value} of numba: its version, threads, threading layer, cache folder and cached kernels."""
    import numba

    from .compile_kernels import cache_folder, cached_kernels

    cached, total = cached_kernels()
    try:
        layer = numba.threading_layer()
    except ValueError:  # no parallel kernel has run in this process yet
        layer = f"not chosen yet (NUMBA_THREADING_LAYER={numba.config.THREADING_LAYER})"
    return {
        "threads": f"{numba.get_num_threads()} (NUMBA_NUM_THREADS={numba.config.NUMBA_NUM_THREADS})",
        "threading layer": layer,
        "cache": cache_folder(),
        "kernels": f"{cached} of {total} compiled and cached"
        + ("" if cached == total else "; `sake compile` compiles the rest (once per install)"),
    }


def describe_install():
    """The text of ``sake info``."""
    lines = [
        f"sakecli        {__version__}",
        f"python         {sys.version.split()[0]} ({platform.python_implementation()}, {sys.executable})",
        f"platform       {platform.platform()}",
        "",
        "libraries",
    ]
    for name, version, extra in library_versions():
        where = f"  [{extra}]" if extra else ""
        if version is None:
            version = f"not installed ({install_line(extra)})" if extra else "not installed"
        lines.append(f"  {name:14s} {version}{where}")
    lines += ["", f"sparse solver  {sparse_solver()}", "", "BLAS and OpenMP (threadpoolctl)"]
    for user_api, internal_api, version, threads, path in blas_libraries():
        lines.append(f"  {user_api:6s} {internal_api or '?':10s} {version or '?':10s} threads {threads}  {path}")
    lines += ["", "numba"]
    lines += [f"  {key:15s} {value}" for key, value in numba_state().items()]
    return "\n".join(lines)
