"""The local step (paper §2.3-2.4): every neighborhood unfolded, its affine-kernel basis and MDS residual."""

import numpy as np
from threadpoolctl import threadpool_limits

from .. import landmarks as _landmarks
from .. import local as _local
from .. import neighborhoods as _neighborhoods
from .. import steps
from ..chunks import in_order
from ..errors import ParameterError
from ..local import LocalProblem, local_cpu_seconds, neighborhoods_per_call, unfold_chunk
from ..neighborhoods import check_neighborhood_size
from ..policy import LONG_LOCAL_SECONDS, use_global_gram
from ..precomputed import step_local_precomputed


def step_local(
    X, index, graph, d, correction=True, chunk_size=4096, progress=None, smooth=False, global_gram=None, sink=None
):
    """Local MDS coordinates and affine-kernel bases of every neighborhood.

    Parameters
    ----------
    X : (m, D) distinct points (may be None when ``global_gram`` is given)
    index : (m, K+1) neighborhoods
    graph : CSR proximity graph
    d : int
    correction : bool
    chunk_size : int, neighborhoods per batch (working set O(chunk K^2))
    global_gram : (m, m) array, optional, the centred Gram matrix of X (see
        :func:`use_global_gram`; computed here when it applies and is not given)
    sink : callable, optional
        ``sink(start, stop, chunk)`` receives each chunk's results (rows
        start:stop) instead of their being gathered; then None is returned.

    Returns
    -------
    dict with Y (m, K+1, d), basis (m, K, d), rank (m,), mds_residual (m,),
    n_disconnected (m,)
    """
    n, m = index.shape
    _neighborhoods.check_neighborhood_size(m - 1, d)
    if X is not None and d > X.shape[1]:
        raise ParameterError(f"{{dim}} = {d} must not exceed the data's dimension D = {X.shape[1]}; lower {{dim}}")
    if global_gram is None and use_global_gram(n, X.shape[1]):
        global_gram = _local.centred_gram(X)
    if global_gram is not None:
        X = None

    def unfold(members):
        return _local.local_geometry(_local.gram_blocks(X, members, global_gram), members, graph, d, correction, smooth)

    with threadpool_limits(1):  # small LAPACK calls inside the kernel: one BLAS thread is faster (docs/design.md)
        return _local.local_in_chunks(index, d, unfold, chunk_size, progress, sink)


def compute_local(chain, out, writer):
    """Local unfoldings of every neighborhood, written through ``writer`` chunk by chunk; returns the attrs."""
    opts, report = chain.opts, chain.report
    index = out.neighborhoods.index
    d = opts.dim
    n, m = index.shape
    gram = out.graph.gram
    shapes = local_layout(n, m, d)
    for name, (shape, dtype) in shapes.items():
        writer.create(name, shape, dtype)
    totals = {"n_degenerate": 0, "n_disc": 0, "residual": 0.0}

    def sink(start, stop, res):
        for name in shapes:
            writer.append(name, res[name])
        totals["n_degenerate"] += int(np.sum(res["rank"] < d))
        totals["n_disc"] += int(res["n_disconnected"].sum())
        totals["residual"] += float(res["mds_residual"].sum())

    cpu = local_cpu_seconds(n, m)
    if cpu > LONG_LOCAL_SECONDS:
        report.log(
            f"  note: the local stage is O(n K^3): about {cpu / 60:.0f} CPU-minutes for {n} "
            f"neighbourhoods of K + 1 = {m} points; a smaller neighborhoods.K costs far less "
            f"(the default here is {out.graph.default_K})"
        )
    points = out.graph.points(chain.X) if gram is None and not out.graph.precomputed else None
    if out.graph.precomputed:  # unfolded from the graph's own distances (core/precomputed.py), in this process
        step_local_precomputed(
            index, out.graph.proximity_graph, d, opts.local_chunk_size, report.progress("local"), sink
        )
    elif gram is None and getattr(chain.engine, "distributed", False):
        # the neighbourhoods as chunked tasks (a precomputed Gram matrix stays here: it is n x n)
        problem = LocalProblem(points, out.graph.proximity_graph, d, opts.local_correction, opts.local_smooth)
        check_neighborhood_size(m - 1, d)
        report.log(f"  unfolding {n} neighborhoods on {chain.engine.where}")
        bounds = _landmarks.chunk_bounds(n, neighborhoods_per_call(opts.local_chunk_size, m))
        chain.engine.map_chunks(
            unfold_chunk,
            index,
            bounds,
            problem,
            in_order(lambda i, res: sink(*bounds[i], res)),
            report.progress("local"),
        )
    else:
        steps.step_local(
            points,
            index,
            out.graph.proximity_graph,
            d,
            opts.local_correction,
            opts.local_chunk_size,
            report.progress("local"),
            opts.local_smooth,
            gram,
            sink=sink,
        )
    if totals["n_degenerate"]:
        report.log(f"  {totals['n_degenerate']} degenerate neighborhoods (rank < dim): they constrain fewer directions")
    return {
        "n_degenerate": totals["n_degenerate"],
        "n_pairs_without_local_path": totals["n_disc"],
        "mean_mds_residual": totals["residual"] / max(n, 1),
    }


def local_layout(n, m, d):
    """{dataset: (shape, dtype)} of the local step's result for n neighborhoods of m = K + 1 points in R^d."""
    return {
        "Y": ((n, m, d), np.float64),
        "basis": ((n, m - 1, d), np.float64),
        "rank": ((n,), np.int64),
        "mds_residual": ((n,), np.float64),
    }
