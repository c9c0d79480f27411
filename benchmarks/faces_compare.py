"""SAKE against scikit-learn's manifold learners on an image folder (faces, light stage).

Every method embeds the same images (each a point in R^D) into 2-D; each is
scored against the folder's ground truth (truth.npy) by affine_error, and by
the Spearman rank correlation between pairwise distances in the embedding and
in the truth (how well the embedding orders the images). For the light stage
the truth distances are the angles between light directions (lights.npy).

scikit-learn's methods see the points through an exact isometry: the
coordinates of the centred points in the eigenbasis of their Gram matrix
(n x n instead of n x D), which preserves every distance and inner product and
so every method's result, while keeping 221 x 831744 images cheap. SAKE runs
on the raw images, through the same steps as ``sake run``.

    python benchmarks/faces_compare.py --images data/faces --k 6 --K 36
    python benchmarks/faces_compare.py --images data/lightstage --k 8 --K 16 --sklearn-k 8 10 12
"""

import argparse
import os
import time
import warnings

import numpy as np
from scipy.stats import spearmanr

from sakecli.core.quality import affine_error
from sakecli.io.loaders import load_data


def isometric_coordinates(X):
    """(n, r) coordinates with the same pairwise distances as the rows of X (n, D), r <= n."""
    n = X.shape[0]
    G = np.zeros((n, n))
    step = max(1, (1 << 20) // n)
    for a in range(0, X.shape[1], step):
        block = np.array(X[:, a : a + step].T, dtype=np.float64, order="C")
        block -= block.mean(axis=1, keepdims=True)
        G += block.T @ block
    w, V = np.linalg.eigh(G)
    keep = w > w.max() * 1e-12
    return V[:, keep] * np.sqrt(w[keep])


def pairwise(A):
    d = np.sqrt(np.maximum(0.0, ((A[:, None, :] - A[None, :, :]) ** 2).sum(axis=2)))
    return d[np.triu_indices(A.shape[0], 1)]


def truth_distances(folder, U):
    lights = os.path.join(folder, "lights.npy")
    if os.path.isfile(lights):
        L = np.load(lights)
        return np.arccos(np.clip(L @ L.T, -1.0, 1.0))[np.triu_indices(L.shape[0], 1)]
    return pairwise(U)


def sklearn_methods(k, seed=0):
    from sklearn import manifold

    lle = dict(n_neighbors=k, n_components=2, random_state=seed, eigen_solver="dense")
    return {
        "Isomap": manifold.Isomap(n_neighbors=k, n_components=2),
        "LLE": manifold.LocallyLinearEmbedding(method="standard", **lle),
        "MLLE": manifold.LocallyLinearEmbedding(method="modified", **lle),
        "HLLE": manifold.LocallyLinearEmbedding(method="hessian", **lle),
        "LTSA": manifold.LocallyLinearEmbedding(method="ltsa", **lle),
        "SpectralEmbedding": manifold.SpectralEmbedding(n_neighbors=k, n_components=2, random_state=seed),
    }


def run(folder, k, K, sklearn_ks):
    from sakecli import SAKE

    ds = load_data({"images": folder})
    if ds.U is None:
        raise SystemExit(f"{folder} has no truth.npy")
    X, U = ds.X, ds.U
    dtruth = truth_distances(folder, U)
    rows = []

    def score(name, params, fn):
        t = time.perf_counter()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                Z = fn()
            sec = time.perf_counter() - t
            if not np.isfinite(Z).all():
                raise ValueError("non-finite embedding")
            rows.append((name, params, affine_error(Z, U), spearmanr(pairwise(Z), dtruth)[0], sec))
        except Exception as exc:  # a method failing is a result too
            rows.append((name, params, np.nan, np.nan, time.perf_counter() - t))
            print(f"  {name} {params}: failed ({type(exc).__name__}: {str(exc)[:80]})")

    score("SAKE", f"k={k}, K={K}", lambda: SAKE(n_components=2, n_neighbors=k, n_geodesic_neighbors=K).fit_transform(X))
    Y = isometric_coordinates(X)
    for kk in sklearn_ks:
        for name, est in sklearn_methods(kk).items():
            score(name, f"k={kk}", lambda est=est: est.fit_transform(Y))
    return X.shape, rows


def table(shape, rows):
    lines = [
        f"n = {shape[0]} images, D = {shape[1]}",
        "",
        "| method | parameters | affine_error | Spearman(pairwise distances) | seconds |",
        "|---|---|---|---|---|",
    ]
    for name, params, err, rho, sec in rows:
        lines.append(f"| {name} | {params} | {err:.4f} | {rho:.4f} | {sec:.1f} |")
    sake = rows[0][2]
    others = [r for r in rows[1:] if np.isfinite(r[2])]
    best = min(others, key=lambda r: r[2]) if others else None
    if best is not None:
        lines += [
            "",
            f"SAKE affine_error {sake:.4f}; best scikit-learn: {best[0]} ({best[1]}) {best[2]:.4f}; "
            f"SAKE lowest: {'yes' if sake < best[2] else 'no'}",
        ]
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--images", default=os.path.join("data", "faces"))
    ap.add_argument("--k", type=int, default=6)
    ap.add_argument("--K", type=int, default=36)
    ap.add_argument(
        "--sklearn-k",
        type=int,
        nargs="+",
        default=[6, 10, 12],
        help="n_neighbors values tried for every scikit-learn method",
    )
    ap.add_argument("--out", help="also write the markdown table to this file")
    args = ap.parse_args(argv)
    shape, rows = run(args.images, args.k, args.K, args.sklearn_k)
    text = table(shape, rows)
    print(text)
    if args.out:
        with open(args.out, "w") as fh:
            fh.write(text + "\n")


if __name__ == "__main__":
    main()
