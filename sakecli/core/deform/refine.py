"""Local/global as-rigid-as-possible refinement of a deformation (beyond the paper)."""

import numpy as np
import scipy.sparse as sp
from numba import njit
from threadpoolctl import ThreadpoolController

from ..solve import factorize
from .mesh import cotangent_weights, mesh_edges


@njit(cache=True)
def _polar_rotations(S, iterations, tol, out, ok):
    for c in range(S.shape[0]):
        # X = S^T, entries a..i row by row
        a, b, cc = S[c, 0, 0], S[c, 1, 0], S[c, 2, 0]
        d, e, f = S[c, 0, 1], S[c, 1, 1], S[c, 2, 1]
        g, h, i = S[c, 0, 2], S[c, 1, 2], S[c, 2, 2]
        good = True
        for _ in range(iterations):
            # cofactors: X^-T = C / det
            c00, c01, c02 = e * i - f * h, f * g - d * i, d * h - e * g
            c10, c11, c12 = h * cc - i * b, i * a - g * cc, g * b - h * a
            c20, c21, c22 = b * f - cc * e, cc * d - a * f, a * e - b * d
            det = a * c00 + b * c01 + cc * c02
            if not det > 0.0:
                good = False
                break
            z = det ** (-1.0 / 3.0)
            w = 1.0 / (z * det)
            a0, e0, i0, b0, f0 = a, e, i, b, f
            a, b, cc = 0.5 * (z * a + w * c00), 0.5 * (z * b + w * c01), 0.5 * (z * cc + w * c02)
            d, e, f = 0.5 * (z * d + w * c10), 0.5 * (z * e + w * c11), 0.5 * (z * f + w * c12)
            g, h, i = 0.5 * (z * g + w * c20), 0.5 * (z * h + w * c21), 0.5 * (z * i + w * c22)
            # quadratic convergence: once a step moves the entries by < 1e-6 the next moves them by ~1e-12
            if max(abs(a - a0), abs(e - e0), abs(i - i0), abs(b - b0), abs(f - f0)) < 1e-6:
                # one more step reaches machine precision
                c00, c01, c02 = e * i - f * h, f * g - d * i, d * h - e * g
                c10, c11, c12 = h * cc - i * b, i * a - g * cc, g * b - h * a
                c20, c21, c22 = b * f - cc * e, cc * d - a * f, a * e - b * d
                det = a * c00 + b * c01 + cc * c02
                w = 1.0 / det
                a, b, cc = 0.5 * (a + w * c00), 0.5 * (b + w * c01), 0.5 * (cc + w * c02)
                d, e, f = 0.5 * (d + w * c10), 0.5 * (e + w * c11), 0.5 * (f + w * c12)
                g, h, i = 0.5 * (g + w * c20), 0.5 * (h + w * c21), 0.5 * (i + w * c22)
                break
        err = max(
            abs(a * a + d * d + g * g - 1.0),
            abs(b * b + e * e + h * h - 1.0),
            abs(cc * cc + f * f + i * i - 1.0),
            abs(a * b + d * e + g * h),
            abs(a * cc + d * f + g * i),
            abs(b * cc + e * f + h * i),
        )
        ok[c] = good and err <= tol
        out[c, 0, 0], out[c, 0, 1], out[c, 0, 2] = a, b, cc
        out[c, 1, 0], out[c, 1, 1], out[c, 1, 2] = d, e, f
        out[c, 2, 0], out[c, 2, 1], out[c, 2, 2] = g, h, i


@njit(cache=True)
def _orthonormal_to(u, v, out):
    """out = the unit vector of v minus its part along the unit vector u (any unit vector orthogonal to u
    when that vanishes)."""
    d = u[0] * v[0] + u[1] * v[1] + u[2] * v[2]
    for k in range(3):
        out[k] = v[k] - d * u[k]
    n = np.sqrt(out[0] ** 2 + out[1] ** 2 + out[2] ** 2)
    if n <= 1e-150:
        k = 0 if abs(u[0]) <= min(abs(u[1]), abs(u[2])) else (1 if abs(u[1]) <= abs(u[2]) else 2)
        for m in range(3):
            out[m] = (1.0 if m == k else 0.0) - u[k] * u[m]
        n = np.sqrt(out[0] ** 2 + out[1] ** 2 + out[2] ** 2)
    for k in range(3):
        out[k] /= n


@njit(cache=True)
def _cross(a, b, out):
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


@njit(cache=True)
def _jacobi_rotations(S, redo, out):
    # argmax_R tr(R S) = V U^T for S = U Sigma V^T, with U and V proper rotations and the sign of the smallest
    # singular value left in Sigma (then tr(R S) = s1 + s2 +- s3 is the largest over all rotations): V from the
    # cyclic Jacobi eigenvectors of S^T S, u_k = S v_k / |S v_k| made orthonormal, u3 = u1 x u2, v3 = v1 x v2
    B = np.empty((3, 3))
    V = np.empty((3, 3))
    v1, v2, v3, u1, u2, u3, w = (
        np.empty(3),
        np.empty(3),
        np.empty(3),
        np.empty(3),
        np.empty(3),
        np.empty(3),
        np.empty(3),
    )
    for c in redo:
        A = S[c]
        for i in range(3):
            for j in range(3):
                B[i, j] = A[0, i] * A[0, j] + A[1, i] * A[1, j] + A[2, i] * A[2, j]
                V[i, j] = 1.0 if i == j else 0.0
        for _ in range(30):
            off = B[0, 1] ** 2 + B[0, 2] ** 2 + B[1, 2] ** 2
            if off <= 1e-30 * (B[0, 0] ** 2 + B[1, 1] ** 2 + B[2, 2] ** 2):
                break
            for p, q in ((0, 1), (0, 2), (1, 2)):
                if B[p, q] == 0.0:
                    continue
                theta = (B[q, q] - B[p, p]) / (2.0 * B[p, q])
                t = (1.0 if theta >= 0 else -1.0) / (abs(theta) + np.sqrt(theta * theta + 1.0))
                cs = 1.0 / np.sqrt(t * t + 1.0)
                sn = t * cs
                for k in range(3):  # B <- B J, V <- V J (columns p, q)
                    bp, bq = B[k, p], B[k, q]
                    B[k, p], B[k, q] = cs * bp - sn * bq, sn * bp + cs * bq
                    vp, vq = V[k, p], V[k, q]
                    V[k, p], V[k, q] = cs * vp - sn * vq, sn * vp + cs * vq
                for k in range(3):  # B <- J^T B (rows p, q)
                    bp, bq = B[p, k], B[q, k]
                    B[p, k], B[q, k] = cs * bp - sn * bq, sn * bp + cs * bq
        # the two largest eigenvalues' columns
        a, b = 0, 1
        if B[1, 1] > B[0, 0]:
            a, b = 1, 0
        if B[2, 2] > B[a, a]:
            a, b = 2, a
        elif B[2, 2] > B[b, b]:
            b = 2
        for k in range(3):
            v1[k], v2[k] = V[k, a], V[k, b]
        for k in range(3):
            u1[k] = A[k, 0] * v1[0] + A[k, 1] * v1[1] + A[k, 2] * v1[2]
            w[k] = A[k, 0] * v2[0] + A[k, 1] * v2[1] + A[k, 2] * v2[2]
        n1 = np.sqrt(u1[0] ** 2 + u1[1] ** 2 + u1[2] ** 2)
        if n1 <= 1e-150:  # S = 0: every rotation is as good
            for i in range(3):
                for j in range(3):
                    out[c, i, j] = 1.0 if i == j else 0.0
            continue
        for k in range(3):
            u1[k] /= n1
        _orthonormal_to(u1, w, u2)
        _cross(u1, u2, u3)
        for k in range(3):
            w[k] = v2[k]
        _orthonormal_to(v1, w, v2)
        _cross(v1, v2, v3)
        for i in range(3):
            for j in range(3):
                out[c, i, j] = v1[i] * u1[j] + v2[i] * u2[j] + v3[i] * u3[j]


def best_rotations(S, iterations=10, tol=1e-9):
    """argmax_R tr(R S), R a rotation, for a stack S (c, 3, 3): R = V U^T with S = U Sigma V^T.

    R is the orthogonal polar factor of S^T, found by Higham's scaled Newton
    iteration X <- (z X + X^-T / z) / 2 with z = det(X)^(-1/3) (a numba loop,
    faster than batched SVDs); matrices where it has not converged, or with
    det S <= 0 (a flat neighborhood, or a reflection), are solved by Jacobi
    eigenvectors of S^T S with the sign fix (also a numba loop: NumPy's batched
    SVD of the 10% of a tube's vertices that need it took as long as the
    Newton iteration of all of them).
    """
    S = np.ascontiguousarray(S, dtype=np.float64)
    X = np.empty_like(S)
    ok = np.zeros(len(S), np.bool_)
    _polar_rotations(S, iterations, tol, X, ok)
    redo = np.flatnonzero(~ok)
    if redo.size:
        _jacobi_rotations(S, redo, X)
    return X


@njit(cache=True)
def _covariances(i, j, w, d, Z, S):
    S[:] = 0.0
    for e in range(i.size):
        a, b = i[e], j[e]
        for p in range(3):
            wd = w[e] * d[e, p]
            for q in range(3):
                S[a, p, q] += wd * (Z[b, q] - Z[a, q])


@njit(cache=True)
def _add_neighbour_rotations(i, j, w, R, scale, S):
    # S_i += scale sum_j w_ij R_j^T: the bending term's pull of R_i towards its neighbours' rotations
    for e in range(i.size):
        a, b = i[e], j[e]
        for p in range(3):
            for q in range(3):
                S[a, p, q] += scale * w[e] * R[b, q, p]


@njit(cache=True)
def _rotated_rhs(i, j, w, d, R, rhs):
    rhs[:] = 0.0
    for e in range(i.size):
        a, b = i[e], j[e]
        for p in range(3):
            r = w[e] * (R[a, p, 0] * d[e, 0] + R[a, p, 1] * d[e, 1] + R[a, p, 2] * d[e, 2])
            rhs[a, p] -= r
            rhs[b, p] += r


@njit(cache=True)
def _surface_energy(i, j, w, d, Z, R):
    # sum_(i,j) w_ij |(z_j - z_i) - R_i (x_j - x_i)|^2
    s = 0.0
    for e in range(i.size):
        a, b = i[e], j[e]
        for p in range(3):
            r = Z[b, p] - Z[a, p] - (R[a, p, 0] * d[e, 0] + R[a, p, 1] * d[e, 1] + R[a, p, 2] * d[e, 2])
            s += w[e] * r * r
    return s


#: Anderson acceleration keeps this many previous iterates (Peng et al. 2018 use 5 for local/global solvers)
ANDERSON_DEPTH = 5


_CONTROLLER = []


def _one_blas_thread():
    """A context limiting BLAS and OpenMP to one thread, from one kept ThreadpoolController: threadpool_limits
    scans the loaded libraries (reading /proc/self/maps) at every call, up to a sixth of a small mesh's
    frame; the controller, made at the first refinement (after the factorization loaded its libraries),
    scans once."""
    if not _CONTROLLER:
        _CONTROLLER.append(ThreadpoolController())
    return _CONTROLLER[0].limit(limits=1)


class Refiner:
    """Local/global as-rigid-as-possible iterations with one kept factorization.

    Energy sum_(i,j) w_ij |(z_j - z_i) - R_i (x_j - x_i)|^2 over directed
    pairs (every mesh edge both ways with cotangent weights, or each point's
    K nearest neighbours with unit weights), the handles held at their
    targets, plus, with ``bending`` > 0, the smooth-rotation term
    bending * l^2 sum_(i,j) w_ij |R_i - R_j|_F^2 (l^2 the mean squared pair
    length, so that ``bending`` has no unit; Levi & Gotsman's SR-ARAP).  The
    surface energy alone has no bending stiffness: a bent tube lowers it by
    flattening its section (the outer side stretches less), further at every
    iteration; the rotation term makes that flattening cost what bending the
    wall costs.  The local step fits each R_i (Procrustes,
    :func:`best_rotations`; with the bending term against the neighbours'
    rotations of the previous step); the global step solves the fixed
    Laplacian system of the free points with a factorization made once.

    Parameters
    ----------
    X : (n, 3) rest positions
    pairs : (e, 2) directed pairs (i, j), weights : (e,)
    handles : (h,) fixed indices
    bending : float >= 0, weight of the smooth-rotation term
    """

    def __init__(self, X, pairs, weights, handles, bending=0.0):
        n = X.shape[0]
        self.n = n
        self.i = np.ascontiguousarray(pairs[:, 0], np.int64)
        self.j = np.ascontiguousarray(pairs[:, 1], np.int64)
        self.w = np.ascontiguousarray(weights, np.float64)
        self.d = np.ascontiguousarray(X[self.j] - X[self.i])
        self.bending = float(bending) * float(np.sum(self.w * np.sum(self.d**2, axis=1)) / np.sum(self.w))
        e = len(pairs)
        D = sp.csr_matrix(
            (np.r_[-np.ones(e), np.ones(e)], (np.r_[np.arange(e), np.arange(e)], np.r_[self.i, self.j])), shape=(e, n)
        )
        L = (D.T @ sp.diags(self.w) @ D).tocsr()
        free = np.ones(n, bool)
        free[handles] = False
        self.free, self.fixed = np.flatnonzero(free), np.asarray(handles)
        self.L_fc = L[self.free][:, self.fixed]
        self.solve, _ = factorize(L[self.free][:, self.free])
        self._S = np.empty((n, 3, 3))
        self._rhs = np.empty((n, 3))
        self._R = None

    def rotations(self, Z):
        """Best rotations (n, 3, 3) of every point's pairs (the local step)."""
        _covariances(self.i, self.j, self.w, self.d, np.ascontiguousarray(Z, np.float64), self._S)
        if self.bending and self._R is not None:
            _add_neighbour_rotations(self.i, self.j, self.w, self._R, 2.0 * self.bending, self._S)
        self._R = best_rotations(self._S)
        return self._R

    def energy(self, Z):
        """The surface energy of positions Z with their best rotations (the bending term left out)."""
        Z = np.ascontiguousarray(Z, np.float64)
        _covariances(self.i, self.j, self.w, self.d, Z, self._S)
        return float(_surface_energy(self.i, self.j, self.w, self.d, Z, best_rotations(self._S)))

    def step(self, Z, fixed_targets):
        """One local + global iteration; returns the new Z."""
        R = self.rotations(Z)
        _rotated_rhs(self.i, self.j, self.w, self.d, R, self._rhs)
        out = np.empty_like(Z)
        out[self.fixed] = fixed_targets
        out[self.free] = self.solve(np.asfortranarray(self._rhs[self.free] - self.L_fc @ fixed_targets))
        return out

    def run(self, Z, fixed_targets, iterations, anderson=0, more=0, until=0.0):
        """``iterations`` local/global steps from Z (handles set to their targets first).

        With ``anderson`` = m > 0 the steps are Anderson-accelerated: each new
        iterate is the combination of the last m + 1 step results whose
        residuals (result - iterate) combine to the smallest one; when the
        residual grows the history restarts from a plain step.  The first
        local step fits the rotations without the bending term (the result
        depends on Z alone, not on earlier calls).  With ``more`` > 0 (and
        Anderson) up to ``more`` further steps follow while the surface energy
        still falls: the run stops at the first step from ``iterations`` on
        whose iterate has an energy less than ``until`` (relative) below the
        one two steps before.  ``last_iterations`` holds the count run.

        Returns
        -------
        (n, 3) positions after the last step
        """
        with _one_blas_thread():  # 3-column solves and vector sums: one BLAS thread is faster, never oversubscribed
            return self._run(
                np.array(Z, dtype=np.float64), fixed_targets, int(iterations), int(anderson), int(more), float(until)
            )

    def _run(self, Z, fixed_targets, iterations, anderson, more=0, until=0.0):
        Z[self.fixed] = fixed_targets
        self._R = None
        self.last_iterations = iterations
        if not anderson:
            for _ in range(iterations):
                Z = self.step(Z, fixed_targets)
            return Z
        free = self.free
        x = Z[free].ravel()
        dF, dG = [], []  # differences of the last (at most anderson) consecutive residuals and step results
        f_prev = g_prev = None
        last = np.inf
        energies = []
        most = iterations + max(more, 0)
        for it in range(most):
            Z[free] = x.reshape(-1, 3)
            g = self.step(Z, fixed_targets)[free].ravel()
            if it == most - 1:
                x = g
                break
            if more and it >= iterations - 3:  # the energy of this iterate (its rotations are those of the step)
                energies.append(float(_surface_energy(self.i, self.j, self.w, self.d, Z, self._R)))
                # two steps, not one: an accelerated step may raise the energy a little before the next lowers it
                if len(energies) >= 3 and it >= iterations - 1 and energies[-3] - energies[-1] <= until * energies[-1]:
                    x = g
                    break
            elif it == iterations - 1:
                x = g
                break
            f = g - x
            norm = float(f @ f)
            if norm > last:
                dF, dG, f_prev = [], [], None
            last = norm
            if f_prev is not None:
                dF.append(f - f_prev)
                dG.append(g - g_prev)
                if len(dF) > anderson:
                    dF.pop(0)
                    dG.pop(0)
            f_prev, g_prev = f, g
            if dF:
                x = g - anderson_mix(np.array(dF), np.array(dG), f)
            else:
                x = g
        self.last_iterations = it + 1
        Z[free] = x.reshape(-1, 3)
        return Z


def neighborhood_pairs(nb_ptr, nb_idx):
    """(e, 2) directed pairs centre -> member of every neighborhood (ragged, centre first)."""
    sizes = np.diff(nb_ptr)
    centre = np.repeat(nb_idx[nb_ptr[:-1]], sizes - 1)
    mask = np.ones(nb_idx.size, bool)
    mask[nb_ptr[:-1]] = False
    return np.column_stack([centre, nb_idx[mask]])


def anderson_mix(dF, dG, f):
    """dG^T gamma with gamma = argmin |f - dF^T gamma| (dF, dG: (m, N) rows of differences; f: (N,)).

    Solved by its m x m normal equations (m <= 5): the least-squares solve of the N x m system cost as
    much as a quarter of a refinement step on a 10,000-vertex mesh.
    """
    gram = dF @ dF.T
    gamma = np.linalg.lstsq(gram, dF @ f, rcond=1e-12)[0]
    return gamma @ dG


def refine_pairs(X, faces, nb_ptr, nb_idx):
    """Directed pairs and weights of the refinement energy (mesh edges if faces, else neighborhoods).

    On a mesh, vertices that no face uses (stray or duplicated points of a file) have no edge, so the
    global step's system would be singular for them; they are tied to the others by the neighborhood
    pairs that touch them (both ways), each weighted like a mean mesh edge.

    Returns
    -------
    pairs : (e, 2) int64, weights : (e,)
    """
    if faces is None:
        pairs = neighborhood_pairs(nb_ptr, nb_idx)
        return pairs, np.ones(len(pairs))
    E = mesh_edges(faces)
    w = cotangent_weights(X, faces, E)
    pairs, wts = np.r_[E, E[:, ::-1]], np.r_[w, w]
    unused = np.ones(X.shape[0], bool)
    unused[np.asarray(faces).ravel()] = False
    if np.any(unused):
        nb = neighborhood_pairs(nb_ptr, nb_idx)
        tie = nb[unused[nb[:, 0]] | unused[nb[:, 1]]]
        tie = np.unique(np.r_[tie, tie[:, ::-1]], axis=0)
        scale = float(np.mean(np.abs(w))) if w.size else 1.0
        pairs, wts = np.r_[pairs, tie], np.r_[wts, np.full(len(tie), scale)]
    return pairs, wts


def truss_pairs(pole_nb, weight):
    """Directed pairs (both ways) pole -> members of its neighborhood, each with ``weight``."""
    centre = np.concatenate([np.full(len(nb) - 1, nb[0]) for nb in pole_nb])
    other = np.concatenate([nb[1:] for nb in pole_nb])
    pairs = np.r_[np.column_stack([centre, other]), np.column_stack([other, centre])]
    return pairs, np.full(len(pairs), weight)
