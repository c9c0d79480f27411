"""The neighborhoods step (paper §2.2): geodesic K-neighborhoods on the proximity graph."""

from .. import neighborhoods as _neighborhoods


def step_neighborhoods(graph, K, pad_small=False):
    """Geodesic K-neighborhoods: dict with index (m, K+1) and distance (m, K+1).

    ``pad_small``: components of s <= K points get neighbourhoods of s - 1
    (see :func:`neighborhoods.geodesic_neighborhoods`).
    """
    index, distance = _neighborhoods.geodesic_neighborhoods(graph, K, pad_small)
    return {"index": index, "distance": distance}
