"""Out-of-sample extension: SAKE.transform against scikit-learn's LTSA / LLE / Isomap transform.

Swiss roll (n = 2000, seed 0) with 10% of the points held out (seeded split).
Each method is fitted on the training points; the held-out points are placed
with ``transform``; errors are measured in the affine frame fitted
(truth <- Z) on the training points:

    heldout = ||[Z_new 1] B - U_new||_F / ||U_new - mean||_F,  B = lstsq([Z_train 1], U_train)
    train   = the same for the training points (the in-sample affine_error)

Also reported for SAKE: the reproduction of the training points by transform
(relative to the embedding's diameter), with and without the exact-match rule.

Usage: python benchmarks/transform_compare.py [--n 2000] [--seed 0] [--dataset swiss_roll]
"""

import argparse
import time

import numpy as np
from sklearn.manifold import Isomap, LocallyLinearEmbedding

from sakecli import SAKE
from sakecli.core.transform import transform_points
from sakecli.data import generators


def frame_error(Z_train, U_train, Z, U):
    B = np.linalg.lstsq(np.column_stack([Z_train, np.ones(len(Z_train))]), U_train, rcond=None)[0]
    pred = np.column_stack([Z, np.ones(len(Z))]) @ B
    return float(np.linalg.norm(pred - U) / np.linalg.norm(U - U.mean(axis=0)))


def run(name, model, X, U, train, test):
    t0 = time.perf_counter()
    Z_train = model.fit_transform(X[train])
    t1 = time.perf_counter()
    Z_new = model.transform(X[test])
    t2 = time.perf_counter()
    return {
        "method": name,
        "train": frame_error(Z_train, U[train], Z_train, U[train]),
        "heldout": frame_error(Z_train, U[train], Z_new, U[test]),
        "fit_s": t1 - t0,
        "transform_s": t2 - t1,
        "model": model,
    }


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=2000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--dataset", default="swiss_roll")
    p.add_argument("--holdout", type=float, default=0.1)
    args = p.parse_args()
    X, U = getattr(generators, args.dataset)(n=args.n, seed=args.seed)
    perm = np.random.default_rng(args.seed).permutation(args.n)
    n_test = int(round(args.holdout * args.n))
    test, train = np.sort(perm[:n_test]), np.sort(perm[n_test:])
    print(f"{args.dataset} n={args.n} seed={args.seed}: {train.size} training, {test.size} held-out points")

    rows = []
    for k, K in ((8, 16), (10, 20), (12, 12)):
        rows.append(run(f"SAKE k={k} K={K}", SAKE(n_neighbors=k, n_geodesic_neighbors=K), X, U, train, test))
    rows.append(run("SAKE defaults", SAKE(), X, U, train, test))
    for k in (10, 12, 15):
        rows.append(
            run(
                f"sklearn LTSA k={k}",
                LocallyLinearEmbedding(n_neighbors=k, n_components=2, method="ltsa", eigen_solver="dense"),
                X,
                U,
                train,
                test,
            )
        )
    rows.append(
        run(
            "sklearn LLE k=12",
            LocallyLinearEmbedding(n_neighbors=12, n_components=2, eigen_solver="dense"),
            X,
            U,
            train,
            test,
        )
    )
    rows.append(run("sklearn Isomap k=10", Isomap(n_neighbors=10, n_components=2), X, U, train, test))
    print(f"{'method':22s} {'train err':>10s} {'held-out err':>13s} {'fit s':>7s} {'transform s':>12s}")
    for r in rows:
        print(f"{r['method']:22s} {r['train']:10.2e} {r['heldout']:13.2e} {r['fit_s']:7.2f} {r['transform_s']:12.3f}")

    # reproduction of the training points
    model = rows[1]["model"]
    Zu = model.embedding_[model.unique_rows_]
    diameter = np.linalg.norm(np.ptp(Zu, axis=0))
    exact = np.max(np.linalg.norm(model.transform(X[train]) - model.embedding_, axis=1)) / diameter
    res = transform_points(
        model.fit_points_,
        model.fit_points_,
        model.graph_,
        Zu,
        model.nbrs_,
        model.n_neighbors_,
        model.n_geodesic_neighbors_,
        2,
        snap=False,
    )
    placed = np.linalg.norm(res["Z"] - Zu, axis=1) / diameter
    print(
        f"\nSAKE k=10 K=20, transform(X_train) vs embedding_, / diameter: max {exact:.1e} (exact-match rule); "
        f"placed as new points: median {np.median(placed):.1e}, max {placed.max():.1e}"
    )


if __name__ == "__main__":
    main()
