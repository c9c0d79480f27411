"""sakecli: Spectral Affine-Kernel Embeddings (SAKE) as a command-line pipeline and a library.

>>> from sakecli import SAKE
>>> Z = SAKE(n_components=2).fit_transform(X)  # doctest: +SKIP
"""

__version__ = "0.1.0"


def __getattr__(name):
    # lazy: `import sakecli` stays cheap for the CLI
    if name == "SAKE":
        from .estimator import SAKE

        return SAKE
    if name == "deform":
        from .core.deform import deform

        return deform
    if name == "view":
        from .view_page import view

        return view
    raise AttributeError(name)


__all__ = ["SAKE", "deform", "view", "__version__"]
