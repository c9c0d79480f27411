"""sakecli: Spectral Affine-Kernel Embeddings (SAKE) as a command-line pipeline and a library.

>>> import sakecli
>>> from sakecli import SAKE
>>> Z = SAKE(n_components=2).fit_transform(X)  # doctest: +SKIP
>>> moved = sakecli.deform(V, handles, targets, faces=F)  # doctest: +SKIP
"""

from ._version import __version__


def __getattr__(name):
    # lazy: `import sakecli` stays cheap for the CLI
    if name in ("SAKE", "estimate_dimension"):
        from . import estimator

        return getattr(estimator, name)
    if name in ("deform", "Deformer"):
        from . import deformation
        from .core.kernels.jit import announce_first_compile

        announce_first_compile()

        return getattr(deformation, name)
    if name == "view":
        from .cli.view import view

        return view
    raise AttributeError(name)


__all__ = ["SAKE", "estimate_dimension", "deform", "Deformer", "view", "__version__"]
