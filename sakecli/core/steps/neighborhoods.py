"""The neighborhoods step (paper §2.2): geodesic K-neighborhoods on the proximity graph."""

from .. import neighborhoods as _neighborhoods
from .. import policy, steps
from ..policy import LARGE


def step_neighborhoods(graph, K, pad_small=False):
    """Geodesic K-neighborhoods: dict with index (m, K+1) and distance (m, K+1).

    ``pad_small``: components of s <= K points get neighbourhoods of s - 1
    (see :func:`neighborhoods.geodesic_neighborhoods`).
    """
    index, distance = _neighborhoods.geodesic_neighborhoods(graph, K, pad_small)
    return {"index": index, "distance": distance}


def compute_neighborhoods(chain, out):
    """Geodesic K-neighborhoods of the graph's points; (datasets, attrs) of the neighborhoods schema."""
    graph = out.graph.proximity_graph
    if graph.shape[0] >= LARGE:
        chain.report.log(f"  bounded Dijkstra from {graph.shape[0]} points (K = {out.K})")
    res = steps.step_neighborhoods(graph, out.K, pad_small=chain.opts.graph_components == "each")
    small = steps.small_components(res["index"], out.graph.labels, out.K)
    if small:
        chain.report.warn(policy.small_components_warning(small, out.K))
    return res, {"K": out.K}
