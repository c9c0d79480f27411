"""The local step (paper §2.3-2.4): every neighborhood unfolded, its affine-kernel basis and MDS residual."""

from threadpoolctl import threadpool_limits

from .. import local as _local
from .. import neighborhoods as _neighborhoods
from ..errors import ParameterError
from ..policy import use_global_gram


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
