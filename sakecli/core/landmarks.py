"""Landmark mode: the full embedding of a well-spread subset, every other point placed from it.

The spectral solve needs one sparse factorization whose cost grows faster than
the number of points (docs/design.md).  Its answer is, however, determined by a
subset that samples the manifold densely enough for a good proximity graph:

1. :func:`select_landmarks` picks ``count`` well-spread points (one per cell of
   a voxel grid sized to give about ``count`` occupied cells, topped up or
   thinned at random to exactly ``count``);
2. the landmarks are embedded by the chain of :func:`sakecli.core.embed.embed_points`,
   with all its policy (noise level, (k, K) retries, the self-check), which
   orchestrates these steps;
3. every point, landmark or not, is placed by the out-of-sample extension of
   :mod:`sakecli.core.transform` (kNN seeds among the landmarks, a geodesic
   neighbourhood through the landmark graph of :func:`placement_neighbors`
   members, local unfolding, affine placement: one compiled pass per point),
   chunk by chunk (:func:`place_points`).  A landmark is at
   distance 0 from itself and keeps its solved coordinate.

Each chunk's placement depends only on the chunk and the landmark fit, so the
chunks can run anywhere (:mod:`sakecli.run.engine`) and give the same bits.

What is checked: the self-check of :mod:`sakecli.core.selfcheck` (distortion,
folds, foreign neighbours, the spectral map before the isometric finish) and
the (k, K) retries run on the landmark solve, and its failures are reported as
for a full solve; a placed point carries the residual of its own local
unfolding (``mds_residual``), not a check of its own.
"""

from dataclasses import dataclass

import numpy as np

from . import policy
from . import transform as _transform
from .chunks import in_order
from .errors import ParameterError
from .graph import NearestIndex

#: ``landmarks: auto`` on a manifold of dimension d <= 2: landmark mode from this many points ...
AUTO_MIN_POINTS = 50_000
#: ... with n / AUTO_FRACTION landmarks, at least AUTO_MIN_LANDMARKS and at most AUTO_LANDMARKS.
#: Measured (benchmarks/bench_scale.py, benchmarks/bench_landmark_quality.py; clean Swiss roll, default k
#: and K, 2 cores, `sake run` end to end): at 50,000 points the full solve took 9.9 s (affine_error
#: 3.5e-5), 10,000 landmarks 3.9-4.6 s (4.8e-5), 20,000 landmarks 5.8 s (1.4e-5); scikit-learn's LTSA 45-51 s
#: (5.9e-4).  With 10,000 landmarks the S with a hole, the irregular roll, two bumps, the flat patch and
#: the roll of height 5 had 0.09-0.98 times the full solve's error.  The landmark solve's error moves
#: with the sample at this level (roll of height 5, voxel landmarks: 8,000 9.8e-5, 10,000 1.6e-5,
#: 12,500 4.6e-5, 20,000 8.1e-6; full solve 2.2e-5).  At 1,000,000 points 50,000 landmarks took 28-34 s
#: (2.4e-5) where the full solve takes minutes and ~7 GiB.
AUTO_FRACTION = 5
AUTO_MIN_LANDMARKS = 10_000
AUTO_LANDMARKS = 50_000
#: ``landmarks: auto`` on 3-manifolds and up: landmark mode (AUTO_LANDMARKS) only from this many points.
#: Measured at 50,000 points (benchmarks/results/landmark_quality.md): 20,000 landmarks of the rolled and
#: bent 3-D boxes gave 1.44-2.21 times the full solve's error (a 3-manifold needs more landmarks for the
#: same spacing), so the full solve is kept there.
AUTO_MIN_POINTS_3D = 200_000
#: fewest landmarks accepted: the landmark solve needs a proximity graph of its own
MIN_LANDMARKS = 100
#: landmark selection methods (:func:`select_landmarks`)
SELECTIONS = ("voxel", "random")
#: seed of the selection in both front ends (fixed: the landmarks depend on the data and the count only)
SELECTION_SEED = 0
#: the selection used by the front ends.  Measured against 'random' (benchmarks/bench_scale.py, one sample
#: each): at 200k points affine_error 4.2e-5 against 4.6e-5 with 20k landmarks, 2.1e-5 against 3.7e-5 with
#: 50k; at 1M points with 100k landmarks 5.2e-5 against 3.4e-5.  Full solves of three 100k samples varied
#: from 1.5e-5 to 2.5e-5, so the error differences are within the sample-to-sample spread; the voxel
#: landmarks are kept for their spacing (their closest pair 3x farther apart than random ones: 1M points,
#: 100k landmarks, 6.0e-4 against 1.9e-4)
DEFAULT_SELECTION = "voxel"


def resolve_landmarks(setting, n, d=2):
    """The number of landmarks for a setting of ``solve.landmarks`` on n points (None: the full solve).

    Parameters
    ----------
    setting : 'auto', 'none' or int
    n : int, number of input points
    d : int, intrinsic dimension (``auto`` depends on it, see :data:`AUTO_MIN_POINTS`)

    Returns
    -------
    int or None

    Raises
    ------
    ParameterError when an integer count is below :data:`MIN_LANDMARKS` or not below n.
    """
    if setting is None or setting == "none":
        return None
    if setting == "auto":
        return auto_landmarks(n, d)
    count = int(setting)
    if count < MIN_LANDMARKS:
        raise ParameterError(
            f"{{solve.landmarks}} = {count} is too few: the landmark solve needs at least "
            f"{MIN_LANDMARKS} landmarks for a proximity graph of its own; raise it, or set "
            f"'none' for the full solve"
        )
    if count >= n:
        raise ParameterError(
            f"{{solve.landmarks}} = {count} must be smaller than the number of points ({n}); "
            f"lower it, or set 'none' for the full solve"
        )
    return count


def auto_landmarks(n, d):
    """Landmarks of ``landmarks: auto`` for n points of a d-manifold, or None (the full solve)."""
    if d >= 3:
        return AUTO_LANDMARKS if n >= AUTO_MIN_POINTS_3D else None
    if n < AUTO_MIN_POINTS:
        return None
    return int(min(AUTO_LANDMARKS, max(AUTO_MIN_LANDMARKS, n // AUTO_FRACTION)))


def random_landmarks(n, count, seed=0):
    """``count`` distinct rows of n drawn uniformly (sorted).

    Returns
    -------
    (count,) int64
    """
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(n, size=count, replace=False)).astype(np.int64)


def voxel_representatives(X, size):
    """One row per occupied cell of the grid of cell side ``size``: the row nearest the cell's centre.

    Parameters
    ----------
    X : (n, D) points
    size : float, cell side

    Returns
    -------
    (cells,) int64 rows, sorted
    """
    X = np.asarray(X, np.float64)
    scaled = (X - np.min(X, axis=0)) / size
    cells = np.floor(scaled).astype(np.int64)
    off_centre = np.sum((scaled - cells - 0.5) ** 2, axis=1)
    extent = cells.max(axis=0) + 1
    if np.sum(np.log2(extent.astype(np.float64))) < 62:  # one integer key per cell
        key = np.zeros(X.shape[0], np.int64)
        for j in range(X.shape[1]):
            key = key * extent[j] + cells[:, j]
    else:
        key = np.unique(cells, axis=0, return_inverse=True)[1].ravel()
    order = np.lexsort((off_centre, key))  # by cell, nearest the centre first
    first = order[np.flatnonzero(np.r_[True, key[order][1:] != key[order][:-1]])]
    return np.sort(first).astype(np.int64)


#: coordinates the voxel grid is laid in (beyond them rows are chosen at random)
VOXEL_MAX_DIM = 8
#: rows per block when a pass over the points is made in blocks (an array without ``block_rows()``)
BLOCK_ROWS = 1 << 18


def row_blocks(X, rows=None):
    """(start, X[start:stop] as float64) for consecutive blocks of X's rows.

    ``rows`` defaults to ``X.block_rows()`` where X has it (a
    :class:`sakecli.io.sources.RowSource`), else :data:`BLOCK_ROWS`.
    """
    n = X.shape[0]
    rows = rows or (X.block_rows() if hasattr(X, "block_rows") else BLOCK_ROWS)
    for start in range(0, n, rows):
        yield start, np.asarray(X[start : min(n, start + rows)], np.float64)


def column_min(X):
    """(D,) the smallest value of each column, in one pass over blocks (``X.column_min`` where X has it)."""
    known = getattr(X, "column_min", None)
    if known is not None:
        return np.asarray(known, np.float64)
    low = np.full(X.shape[1], np.inf)
    for _, block in row_blocks(X):
        low = np.minimum(low, block.min(axis=0))
    return low


def _best_per_cell(cells, off_centre, rows):
    """Of rows grouped by cell (cells: (c, D) int64), the one nearest its cell's centre (the lowest row on ties).

    Returns
    -------
    (cells, off_centre, rows) of the chosen rows, one per distinct cell
    """
    order = np.lexsort((rows, off_centre) + tuple(cells[:, j] for j in range(cells.shape[1] - 1, -1, -1)))
    cells = cells[order]
    first = np.r_[True, np.any(cells[1:] != cells[:-1], axis=1)]
    return cells[first], off_centre[order][first], rows[order][first]


def voxel_representatives_blocks(X, size, low=None, rows=None):
    """:func:`voxel_representatives` in one pass over blocks of rows: the same rows, memory of one block
    and one entry per occupied cell.

    Parameters
    ----------
    X : (n, D) array, memory map or row source (anything with ``shape`` and row slices)
    size : float, cell side
    low : (D,) the grid's origin, the columns' minima (default :func:`column_min`, one more pass)
    rows : int, rows per block (default :func:`row_blocks`)

    Returns
    -------
    (cells,) int64 rows, sorted
    """
    low = column_min(X) if low is None else np.asarray(low, np.float64)
    best = (np.empty((0, X.shape[1]), np.int64), np.empty(0), np.empty(0, np.int64))
    for start, block in row_blocks(X, rows):
        scaled = (block - low) / size
        cells = np.floor(scaled).astype(np.int64)
        off_centre = np.sum((scaled - cells - 0.5) ** 2, axis=1)
        chosen = _best_per_cell(cells, off_centre, np.arange(start, start + block.shape[0], dtype=np.int64))
        best = _best_per_cell(*(np.concatenate([a, b]) for a, b in zip(best, chosen)))
    return np.sort(best[2]).astype(np.int64)


def voxel_landmarks(X, count, seed=0, sample=200_000):
    """``count`` well-spread rows: one per voxel of a grid sized to give about ``count`` occupied cells.

    The cell side is fitted on an evenly strided sample (occupied cells ~
    side^-d for a d-manifold, so a few bisection steps reach the count), the
    grid is then laid over all points in one pass over blocks of rows
    (:func:`voxel_representatives_blocks`: X may be a memory map or a row
    source); the representatives are thinned or topped up at random to
    exactly ``count``.  Data with more than :data:`VOXEL_MAX_DIM` coordinates
    get :func:`random_landmarks`.

    Parameters
    ----------
    X : (n, D) points (array, memory map or row source)
    count : int, 0 < count < n
    seed : int

    Returns
    -------
    (count,) int64 rows, sorted
    """
    n, D = X.shape
    if D > VOXEL_MAX_DIM:
        return random_landmarks(n, count, seed)
    rng = np.random.default_rng(seed)
    stride = max(1, n // sample)
    probe = np.asarray(X[::stride], np.float64)
    target = count / stride  # occupied cells wanted in the sample
    extent = float(np.max(np.ptp(probe, axis=0))) or 1.0
    lo, hi = extent * 1e-6, extent
    for _ in range(40):  # bisection on log(side): occupied cells fall as the side grows
        mid = np.sqrt(lo * hi)
        if voxel_representatives(probe, mid).size > target:
            lo = mid
        else:
            hi = mid
        if hi / lo < 1.02:
            break
    rows = voxel_representatives_blocks(X, np.sqrt(lo * hi))
    if rows.size > count:
        rows = rng.choice(rows, size=count, replace=False)
    elif rows.size < count:
        rows = np.concatenate(
            [rows, other_rows(rows, rng.choice(n - rows.size, size=count - rows.size, replace=False))]
        )
    return np.sort(rows).astype(np.int64)


def other_rows(rows, ranks):
    """The ``ranks``-th rows (0-based) of those not in the sorted distinct ``rows``, without listing them.

    ``rng.choice(n - rows.size, ...)`` mapped so is ``rng.choice`` of the rows not in ``rows`` (the draw
    depends only on the count), in memory of the draw, not of n.
    """
    return ranks + np.searchsorted(rows - np.arange(rows.size), ranks, side="right")


def select_landmarks(X, count, seed=0, method=DEFAULT_SELECTION):
    """``count`` landmark rows of X by ``method`` (:data:`SELECTIONS`).

    Returns
    -------
    (count,) int64 rows, sorted
    """
    if method == "random":
        return random_landmarks(X.shape[0], count, seed)
    if method == "voxel":
        return voxel_landmarks(X, count, seed)
    raise ValueError(f"landmark selection must be one of {', '.join(SELECTIONS)}, got {method!r}")


def placement_neighbors(k, K, noisy):
    """Size of a placed point's geodesic neighbourhood: k on clean data, min(K, 2k) on noisy data.

    Smaller than the fit's K, measured with 50,000 voxel landmarks of 200,000
    points (affine_error of all points / placement seconds, 2 cores): clean
    Swiss roll (k, K) = (8, 16): K = 16 5.88e-6 / 7.6 s, K = 8 5.87e-6 / 4.0 s;
    S with a hole (8, 16): 2.39e-6 / 8.4 s, 2.33e-6 / 4.4 s; rolled 3-box
    (12, 24): 9.31e-5 / 21.5 s, 9.09e-5 / 10.3 s.  On noise the neighbourhood
    averages it, so it stays larger: roll with Gaussian noise 0.1, (19, 95):
    K = 95 1.09e-3 / 199 s, 38 1.11e-3 / 44 s, 19 1.16e-3 / 14 s, 8 1.63e-3.
    The error of landmark mode is that of the landmark solve; the placement's
    neighbourhood only has to fit the affine map from a local unfolding to it.
    """
    return int(min(K, 2 * k)) if noisy else int(min(K, k))


@dataclass
class LandmarkFit:
    """What the placement of a chunk needs from the landmark embedding.

    Attributes
    ----------
    points : (m, D) the distinct landmark points
    graph : (m, m) CSR their proximity graph
    Z : (m, d') their embedding
    k, K, d : int, the graph valence, the placed points' neighbourhood size (:func:`placement_neighbors`) and
        the intrinsic dimension of the fit
    correction, smooth : bool, geodesic curvature correction and local smoothing of the fit's local step
    algorithm : str, the nearest-neighbour search of the fit
    patch : int, where the landmarks were projected (:mod:`sakecli.core.denoise`), the points per patch
        every placed point is projected onto first (:func:`sakecli.core.denoise.placement_patch`); 0: as given
    """

    points: np.ndarray
    graph: object
    Z: np.ndarray
    k: int
    K: int
    d: int
    correction: bool = True
    smooth: bool = False
    algorithm: str = "auto"
    patch: int = 0
    _nbrs: object = None
    _arrays: object = None

    def neighbors(self):
        """The nearest-neighbour index of the landmark points (built once per process; one thread a query,
        the placement splits a chunk's queries over its threads)."""
        if self._nbrs is None:
            self._nbrs = NearestIndex(self.points, self.algorithm, threads=1)
        return self._nbrs

    def graph_arrays(self):
        """The graph as the compiled placement takes it (:func:`sakecli.core.transform.graph_arrays`, once per
        process)."""
        if self._arrays is None:
            self._arrays = _transform.graph_arrays(self.graph)
        return self._arrays

    def __getstate__(self):
        state = dict(self.__dict__)
        state["_nbrs"] = None  # rebuilt where the fit is used (cheaper than sending the tree)
        state["_arrays"] = None
        return state


def place_chunk(X_chunk, fit):
    """Coordinates of one chunk of points from the landmark fit (:func:`sakecli.core.transform.place_chunk`).

    Parameters
    ----------
    X_chunk : (c, D)
    fit : :class:`LandmarkFit`

    Returns
    -------
    dict with Z (c, d'), mds_residual (c,), nearest (c,) int64 (the nearest landmark, by index into
    ``fit.points``), snapped (c,) bool (the point is a landmark)
    """
    out = _transform.place_chunk(
        np.asarray(X_chunk),
        fit.points,
        fit.graph,
        fit.Z,
        fit.neighbors(),
        fit.k,
        fit.K,
        fit.d,
        fit.correction,
        True,
        fit.smooth,
        fit.patch,
        fit.graph_arrays(),
    )
    return {
        "Z": out["Z"],
        "mds_residual": out["mds_residual"],
        "nearest": out["seed_nodes"][:, 0],
        "snapped": out["snapped"],
    }


def chunk_bounds(n, chunk_size):
    """[(start, stop)] covering range(n) in chunks of ``chunk_size`` rows."""
    return [(start, min(n, start + chunk_size)) for start in range(0, n, chunk_size)]


#: placement rows per neighbourhood of ``local.chunk_size`` (:func:`placement_rows`): a placed row holds
#: O(k + K) numbers in the compiled pass (:mod:`sakecli.core.kernels.placement`), not a local step's
#: (K+1)^2 Gram block, and every chunk costs a kNN call, a kernel launch and its threads' wait.  Measured
#: (1,000,000 points, 50,000 landmarks, 2 cores shared, load 2-3): 4,096 rows per chunk 20 us of CPU per
#: point, 65,536 rows 14 us.
PLACEMENT_ROWS_PER_NEIGHBORHOOD = 16


def placement_rows(chunk_size):
    """Rows per placement chunk for a ``local.chunk_size`` of ``chunk_size`` neighbourhoods."""
    return int(chunk_size) * PLACEMENT_ROWS_PER_NEIGHBORHOOD


def placement_chunk_size(chunk_size, fit):
    """Rows per placement chunk (:func:`sakecli.core.transform.bounded_chunk_size`)."""
    return _transform.bounded_chunk_size(chunk_size, fit.K, fit.points.shape[1])


#: what :func:`place_chunk` returns for each row: name -> (dtype, columns: None for one value, 'd' for Z's)
PLACED = {
    "Z": (np.float64, "d"),
    "mds_residual": (np.float64, None),
    "nearest": (np.int64, None),
    "snapped": (np.bool_, None),
}


def placed_arrays(n, fit):
    """Empty {name: array} of :data:`PLACED` for n rows."""
    return {key: np.empty((n, fit.Z.shape[1]) if cols else n, dtype) for key, (dtype, cols) in PLACED.items()}


def place_points(X, fit, chunk_size=65536, engine=None, progress=None, out=None, sink=None, source=None, store=None):
    """Coordinates of every row of X from the landmark fit, chunk by chunk.

    Parameters
    ----------
    X : (n, D) array, memory map or row source (read one chunk at a time)
    fit : :class:`LandmarkFit`
    chunk_size : int, rows per chunk (the working set is O(chunk (k + K)); the front ends take
        :func:`placement_rows` of ``local.chunk_size``)
    engine : :class:`sakecli.run.engine.LocalEngine` or ``DaskEngine``, where the chunks run (default in-process)
    progress : callable ``progress(done, total)``, optional
    out : dict of preallocated arrays Z (n, d'), mds_residual (n,), nearest (n,), snapped (n,), optional
        (e.g. memory maps: nothing of size n is then held here)
    sink : callable ``sink(start, stop, result)``, optional: each chunk's result (a dict as :func:`place_chunk`)
        handed on in row order instead of being gathered (e.g. appended to an HDF5 file); nothing of size n
        is held here
    source : picklable row source (:class:`sakecli.io.sources.RowSource`) of the same rows as X, optional:
        a Dask engine's tasks read their rows from it (the client sends none; default X where X is one)
    store : row store, optional, where the rows are kept as they are computed (the front end hands it in,
        :class:`sakecli.io.zarr_rows.ZarrRows`): ``store.create(n, fit, chunk_rows)`` before the tasks,
        every task ``store.place_into(X_chunk, store.shared(fit), start, stop)`` writes its rows of
        :data:`PLACED` there itself and returns only (snapped count, :func:`placed_digest`); with ``sink``
        too, ``store.read_back(written)`` yields each chunk back, checked against its task's digest, and it
        is handed on

    Returns
    -------
    dict of arrays as :func:`place_chunk` for all n rows (``out`` when given); with ``sink``: None; with
    ``store`` alone: {"store": the store, "n_snapped": int, "bounds": [(start, stop)], "digests": [str]} (a
    digest per chunk, :func:`placed_digest`)
    """
    from .chunks import LocalEngine

    n = X.shape[0]
    bounds = chunk_bounds(n, placement_chunk_size(chunk_size, fit))
    engine = engine or LocalEngine()
    if store is not None:
        store.create(n, fit, bounds[0][1] - bounds[0][0] if bounds else 1)
        summaries = {}
        engine.map_chunks(
            store.place_into, X, bounds, store.shared(fit), summaries.__setitem__, progress, source=source, rows=True
        )
        written = {
            "store": store,
            "n_snapped": int(sum(c for c, _ in summaries.values())),
            "bounds": bounds,
            "digests": [summaries[i][1] for i in range(len(bounds))],
        }
        if sink is None:
            return written
        for start, stop, placed in store.read_back(written):
            sink(start, stop, placed)
        return None
    if sink is None:
        out = placed_arrays(n, fit) if out is None else out

        def gather(start, stop, res):
            for key in out:
                out[key][start:stop] = res[key]

    ordered = in_order(lambda i, res: (sink or gather)(*bounds[i], res))
    engine.map_chunks(place_chunk, X, bounds, fit, ordered, progress, source=source)
    return None if sink is not None else out


def placed_digest(placed):
    """Digest of a chunk's arrays of :data:`PLACED` (16-byte blake2b of their bytes, in that order)."""
    import hashlib

    h = hashlib.blake2b(digest_size=16)
    for key in PLACED:
        h.update(np.ascontiguousarray(placed[key]).tobytes())
    return h.hexdigest()


def landmark_count(opts, n):
    """The landmarks of n input rows under ``opts`` (None: the full solve, always for a distance graph)."""
    if opts.graph_metric == "precomputed":  # no coordinates to select or place from
        return None
    return resolve_landmarks(opts.solve_landmarks, n, opts.dim)


def landmark_rows(X, opts, memo=None):
    """The rows of X the landmark solve embeds (:mod:`sakecli.core.landmarks`), or None for the full solve.

    ``memo`` (a dict, optional) keeps the selection for the count: a front end that checks its settings,
    or its artifacts' freshness, before it embeds the same X passes the same dict and selects once.
    """
    count = landmark_count(opts, X.shape[0])
    if count is None:
        return None
    if memo is not None and count in memo:
        return memo[count]
    rows = select_landmarks(X, count, SELECTION_SEED, landmark_selection(X, opts.dim))
    if memo is not None:
        memo[count] = rows
    return rows


def landmark_selection(X, d):
    """How the landmarks of X are selected: :data:`sakecli.core.landmarks.DEFAULT_SELECTION`, or at random
    when a sample of X is noisy (:func:`sakecli.core.policy.sampled_noise_level`).

    One point per voxel keeps, on a sheet thickened by noise, one point per cell across the thickness
    too: the landmarks fill the noisy slab evenly instead of crowding at the surface (the Swiss roll,
    200,000 points, sigma = 0.5: noise sigma measured on the voxel landmarks 0.67, and the self-check
    failed on seeds 0-2 with affine_error 2.0e-2, 7.3e-2, 0.37); a random subset keeps the noise as it is.
    """
    method = DEFAULT_SELECTION
    if (
        method == "voxel" and X.shape[1] <= VOXEL_MAX_DIM and policy.is_noisy(policy.sampled_noise_level(X, d))
    ):  # (above, the voxels select at random)
        return "random"
    return method


def landmark_fit(emb, X, Z, opts):
    """The :class:`sakecli.core.landmarks.LandmarkFit` of an embedding of landmarks.

    Parameters
    ----------
    emb : :class:`Embedding` whose graph step ran on rows of X
    X : (n, D) the data
    Z : (m, d') the embedding of the graph's distinct points
    opts : the options of the embedding
    """
    return LandmarkFit(
        emb.graph.points(X),
        emb.graph.proximity_graph,
        Z,
        emb.k,
        placement_neighbors(emb.k, emb.K, emb.graph.noisy),
        opts.dim,
        opts.local_correction,
        opts.local_smooth,
        opts.graph_algorithm,
        int(emb.graph.placement_patch or 0),
    )
