"""The steps of the embedding, one module each: graph, neighborhoods, local, assemble, solve.

Each is a pure function of arrays; ``progress`` is an optional callable ``progress(done, total)`` used for
long loops. The chain that runs them, and its policy, is :mod:`sakecli.core.embed`.
"""

from .assemble import step_assemble
from .graph import graph_from_arrays, ranked_components, small_components, step_graph
from .local import step_local
from .neighborhoods import step_neighborhoods
from .solve import (
    COMPONENT_GAP,
    METRIC_GAP,
    PROBE_SWEEPS,
    check_attrs,
    layout_components,
    step_solve,
    step_solve_components,
)

__all__ = [
    "step_graph",
    "graph_from_arrays",
    "ranked_components",
    "small_components",
    "step_neighborhoods",
    "step_local",
    "step_assemble",
    "PROBE_SWEEPS",
    "METRIC_GAP",
    "step_solve",
    "check_attrs",
    "step_solve_components",
    "COMPONENT_GAP",
    "layout_components",
]
