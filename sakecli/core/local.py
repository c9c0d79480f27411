"""Local geometry of every neighborhood (paper §2.3–2.4).

Everything here depends on X only through the Gram block of each centred
neighborhood P_i, so the cost per neighborhood does not grow with D once the
block is formed (docs/design.md).
"""

from dataclasses import dataclass

import numpy as np

from .kernels.local import local_geometry_kernel

#: relative singular value below which an edge direction is taken as missing
DEGENERATE_TOL = 1e-8

#: work per compiled call and thread, in units of m^3 for a neighbourhood of m = K + 1 points (its
#: Floyd-Warshall and its eigensolve are cubic): calls of about a second at most, so the caller regains
#: control between them (progress, memory: the call's Gram blocks are m^2 doubles per neighbourhood)
CALL_WORK_PER_THREAD = 1 << 27
#: CPU seconds per unit, measured on 2 cores (n = 800, K = 199 and 799: 0.5e-8 to 1.6e-8 per unit)
SECONDS_PER_UNIT = 1e-8


def neighborhoods_per_call(chunk_size, m):
    """Neighbourhoods of m points per compiled call: at most ``chunk_size`` and about
    :data:`CALL_WORK_PER_THREAD` units per thread, at least one per thread."""
    import numba

    threads = numba.get_num_threads()
    return int(max(1, min(chunk_size, max(threads, threads * CALL_WORK_PER_THREAD // m**3))))


def local_cpu_seconds(n, m):
    """Estimated CPU seconds of the local stage: n neighbourhoods of m points, O(n m^3)."""
    return n * float(m) ** 3 * SECONDS_PER_UNIT


def center_gram(gram):
    """Double-centre a stack of Gram (or -1/2 squared distance) blocks.

    Parameters
    ----------
    gram : (c, m, m) array

    Returns
    -------
    (c, m, m) array: J G J with J = I - 11^T/m.
    """
    row = gram.mean(axis=2, keepdims=True)
    col = gram.mean(axis=1, keepdims=True)
    total = row.mean(axis=1, keepdims=True)
    return gram - row - col + total


def centred_gram(X, block_bytes=8 << 20):
    """X X^T of the centred points in float64, without copying X whole.

    Accumulated over column blocks of about ``block_bytes`` so that X (float32
    for images) is never upcast in one piece; each block is transposed into a
    contiguous (columns x n) array, which BLAS multiplies ~10x faster than
    X[:, a:b] @ X[:, a:b].T (221 x 831744 images: 16 s -> 1.3 s).

    Parameters
    ----------
    X : (n, D) array

    Returns
    -------
    (n, n) float64
    """
    n = X.shape[0]
    gram = np.zeros((n, n))
    step = max(1, (block_bytes // 8) // max(n, 1))
    for a in range(0, X.shape[1], step):
        block = np.array(X[:, a : a + step].T, dtype=np.float64, order="C")
        block -= block.mean(axis=1, keepdims=True)
        gram += block.T @ block
    return gram


def gram_blocks(X, members, global_gram=None, chunk=None):
    """Gram blocks of the centred neighborhoods.

    Parameters
    ----------
    X : (n, D) array
        The points (ignored when ``global_gram`` is given).
    members : (c, m) int64
        Neighborhood members.
    global_gram : (n, n) array, optional
        X X^T of the (globally centred) points, the cheap route for huge D.
    chunk : int, optional
        Form the blocks this many neighborhoods at a time (the working copy
        of the points is then (chunk, m, D), not (c, m, D)); each block is
        computed alone, so the result does not depend on it.

    Returns
    -------
    (c, m, m) float64
    """
    if chunk is not None and members.shape[0] > chunk:
        out = np.empty(members.shape + (members.shape[1],))
        for start in range(0, members.shape[0], chunk):
            out[start : start + chunk] = gram_blocks(X, members[start : start + chunk], global_gram)
        return out
    if global_gram is not None:
        G = global_gram[members[:, :, None], members[:, None, :]].astype(np.float64)
        return center_gram(G)
    return point_set_grams(X[members])


def point_set_grams(P):
    """Gram blocks of a stack of centred point sets.

    Parameters
    ----------
    P : (c, m, D) array, the points of each set

    Returns
    -------
    (c, m, m) float64: (P_i - mean) (P_i - mean)^T
    """
    P = np.array(P, dtype=np.float64)
    P -= P.mean(axis=1, keepdims=True)
    return P @ np.swapaxes(P, 1, 2)


def local_geometry(gram, members, graph, d, correction=True, smooth=False, tol=DEGENERATE_TOL):
    """Local coordinates and affine-kernel basis of a chunk of neighborhoods.

    For each neighborhood P_i: PCA tangent plane, shortest paths inside the
    induced subgraph with the geodesic curvature correction (§2.3; exact on
    flat data, see kernels/local._corrected_length), classical MDS into R^d, and an
    orthonormal basis V_d of the row space of the edge matrix E_i (§2.4), so
    that L_i^T L_i = B^T (I_K - V_d V_d^T) B with B = [1, -I_K]: the paper's
    sum over the K - d kernel vectors w^p, without computing them.

    Parameters
    ----------
    gram : (c, m, m) centred Gram blocks
    members : (c, m) int64 neighborhood members (centre first)
    graph : scipy.sparse.csr_matrix, the proximity graph
    d : int, target dimension
    correction : bool, geodesic curvature correction (§2.3)
    smooth : bool, fit the normal offsets used by the correction with a quadratic
    tol : float, relative singular value below which an edge direction counts as missing

    Returns
    -------
    dict with
        Y : (c, m, d) local MDS coordinates
        basis : (c, m-1, d) affine-kernel basis
        rank : (c,) rank of each edge matrix
        mds_residual : (c,)
        n_disconnected : (c,) pairs with no path inside P_i
    """
    Y, basis, rank, residual, n_disc = local_geometry_kernel(
        np.ascontiguousarray(members, np.int64),
        np.ascontiguousarray(gram, np.float64),
        graph.indptr.astype(np.int64),
        graph.indices.astype(np.int64),
        int(d),
        bool(correction),
        bool(smooth),
        float(tol),
    )
    return {"Y": Y, "basis": basis, "rank": rank, "mds_residual": residual, "n_disconnected": n_disc}


def empty_local(n, m, d):
    """Arrays for the local results of n neighborhoods of m points in R^d (see :func:`local_geometry`)."""
    return {
        "Y": np.empty((n, m, d)),
        "basis": np.empty((n, m - 1, d)),
        "rank": np.empty(n, np.int64),
        "mds_residual": np.empty(n),
        "n_disconnected": np.empty(n, np.int64),
    }


def local_in_chunks(index, d, unfold, chunk_size=4096, progress=None, sink=None):
    """Run ``unfold(members) -> dict`` (:func:`local_geometry`'s) over chunks of the rows of ``index``.

    Parameters
    ----------
    index : (n, m) int64 neighborhoods
    d : int
    unfold : callable, (c, m) members -> the dict of :func:`local_geometry` for them
    chunk_size : int, neighborhoods per call at most (working set O(chunk_size m^2); fewer at large m,
        :func:`neighborhoods_per_call`)
    progress : callable ``progress(done, total)``, optional
    sink : callable ``sink(start, stop, chunk)``, optional: receives each chunk's
        results (rows start:stop) instead of their being gathered; then None is returned

    Returns
    -------
    the gathered dict (arrays of :func:`empty_local`), or None with ``sink``
    """
    n, m = index.shape
    out = None
    if sink is None:
        out = empty_local(n, m, d)

        def sink(start, stop, res):
            for key in out:
                out[key][start:stop] = res[key]

    step = neighborhoods_per_call(chunk_size, m)
    for start in range(0, n, step):
        stop = min(n, start + step)
        sink(start, stop, unfold(index[start:stop]))
        if progress is not None:
            progress(stop, n)
    return out


@dataclass
class LocalProblem:
    """What :func:`unfold_chunk` needs besides a chunk of neighbourhoods (shared by every chunk).

    Attributes
    ----------
    points : (m, D) the distinct points
    graph : (m, m) CSR proximity graph
    d : int
    correction, smooth : bool, see :func:`local_geometry`
    """

    points: np.ndarray
    graph: object
    d: int
    correction: bool = True
    smooth: bool = False


def unfold_chunk(members, problem):
    """:func:`local_geometry` of a chunk of neighbourhoods (c, m) of a :class:`LocalProblem`: a pure
    function of its arguments, so it can run anywhere (:mod:`sakecli.run.engine`) and give the same bits."""
    from threadpoolctl import threadpool_limits

    members = np.asarray(members, np.int64)
    with threadpool_limits(1):  # as steps.step_local
        return local_geometry(
            gram_blocks(problem.points, members), members, problem.graph, problem.d, problem.correction, problem.smooth
        )
