"""``sake dimension``: the intrinsic dimension of a config's data, measured and worded."""

from ..core.dimension import estimate_dimension
from ..errors import DataError
from ..io.loaders import load_data
from .config import embed_options


def dimension_of(cfg, max_dim=None):
    """Intrinsic-dimension estimate of a config's data (see :func:`sakecli.core.dimension.estimate_dimension`):
    its Q test embeds them with the config's options, as `sake run` would."""
    ds = load_data(cfg["data"])
    try:
        return estimate_dimension(ds.X, embed_options(cfg), max_dim=max_dim)
    except ValueError as exc:
        raise DataError(str(exc)) from None


def describe_dimension(res):
    """Text lines: the estimate and the evidence for it."""
    per_k = res["mle_per_k"]
    lines = [
        f"mle            {res['mle']:.2f}  (Levina-Bickel, {per_k.min():.2f} to {per_k.max():.2f} over "
        f"{per_k.size} neighbour counts)",
        f"local pca      {res['pca']}  (cumulative variance "
        + " ".join(f"{v:.3f}" for v in res["pca_cumulative"])
        + ")",
    ]
    if res["q"] is not None:
        lines.append(
            f"q test         {res['q']}  (median relative position error per d: "
            + "  ".join(f"d={d}: {e:.2e}" for d, e in zip(res["q_candidates"], res["q_errors"]))
            + ")"
        )
        for d, w in zip(res["q_candidates"], res["q_eigenvalues"]):
            lines.append(f"  eigenvalues of Q_{d} / mean diag   " + " ".join(f"{v:.2e}" for v in w))
    else:
        lines.append(f"q test         -  ({res['q_note']})")
    lines.append(f"dimension      {res['estimate']}")
    return lines
