"""Limits of the numerical core that the parameter table (:mod:`sakecli.params`) takes as its bounds.

Imports nothing heavy: the command line reads them before it loads the numerical stack.
"""

from .errors import ParameterError

#: factorizations of the solve stage (sakecli.core.solve.factorize)
FACTORIZATIONS = ("auto", "cholmod", "superlu")
#: seeds of the eigensolvers' start vectors are 32-bit (solve.seed of both configs)
MAX_SEED = 2**32 - 1


def minimum_neighborhood_size(d):
    """Smallest K (neighbours of a point, itself not counted) the local stage can use in dimension ``d``.

    A neighborhood of K + 1 points has an affine kernel of K - d directions;
    with a single direction (K = d + 1) the quadratic form pins the points
    down too weakly (affine_error 0.99 on the Swiss roll with K = 3, d = 2),
    so at least two are needed: K >= d + 2.
    """
    return int(d) + 2


def check_neighborhood_size(K, d):
    """Raise ParameterError when K is too small for dimension ``d`` (see :func:`minimum_neighborhood_size`)."""
    need = minimum_neighborhood_size(d)
    if K < need:
        raise ParameterError(
            f"'{{neighborhoods.K}}' must be at least {{dim}} + 2 = {need} (each neighborhood "
            f"needs an affine kernel of at least two directions), got {K}"
        )
