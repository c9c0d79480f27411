"""Compare `sakecli.deform` with libigl's ARAP on the bar bend, the bar twist and the bunny.

Not part of the test suite (needs ``pip install libigl``).  Prints a markdown table: wall time,
handle error (max, relative to the bounding-box diagonal), RMS relative edge-length change, volume
change and, on the bar, the mid-section roundness (min / max radius of the ring nearest z = 2).

    python benchmarks/deform_compare.py [--repeat 3] [--refine 20 40] [--out table.md]

Times are the best of ``--repeat`` runs, each from the rest mesh: SAKE includes neighborhoods,
assembly, factorization, eigensolve (and refinement); ARAP includes its precomputation and starts
from the rest pose, as libigl's examples do.
"""

import argparse
import time

import numpy as np

from sakecli.core import deform as core
from sakecli.core.deform_metrics import edge_length_change, mesh_volume, section_roundness
from sakecli.core.mesh import mesh_edges
from sakecli.deform_stage import load_deform_config, select_handles
from sakecli.mesh_io import read_geometry

CASES = (
    ("bar bend", "configs/fig13_bar_bend.yaml", {"poles": 0, "refine": 0}),
    ("bar bend + 20 poles", "configs/fig13_bar_bend.yaml", {"poles": 20, "refine": 0}),
    ("bar twist", "configs/fig13_bar_twist.yaml", {"poles": 0, "refine": 0}),
    ("bunny", "configs/fig14_bunny.yaml", {"poles": 0, "refine": 0}),
)


def measures(V, F, Z, H, T, diag, ring):
    edges = mesh_edges(F)
    out = {"handle": float(np.linalg.norm(Z[H] - T, axis=1).max() / diag),
           "edge": edge_length_change(V, Z, edges),
           "volume": mesh_volume(Z, F) / mesh_volume(V, F) - 1.0}
    out["round"] = section_roundness(Z[ring]) if ring is not None else None
    return out


def best_time(fn, repeat):
    best, result = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - t0)
    return best, result


def mid_ring(V, name):
    if not name.startswith("bar"):
        return None
    zc = V[np.argmin(np.abs(V[:, 2] - 2.0)), 2]
    return np.flatnonzero((np.abs(V[:, 2] - zc) < 1e-9) & (np.linalg.norm(V[:, :2], axis=1) > 0.49))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--refine", type=int, nargs="*", default=[20, 40])
    ap.add_argument("--arap", type=int, nargs="*", default=[10, 50, 200])
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    try:
        import igl
    except ImportError:
        igl = None
    rows = ["| case | method | time (s) | handle error | edge-length RMS | volume change | mid-section roundness |",
            "|---|---|---|---|---|---|---|"]
    for name, path, over in CASES:
        cfg = load_deform_config(path, [f"{k}={v}" for k, v in over.items()])
        V, F = read_geometry(cfg["input"])
        H, T, _ = select_handles(V, cfg["handles"])
        diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
        ring = mid_ring(V, name)
        K = cfg["neighborhoods"]["K"]
        runs = [("SAKE spectral", 0)] + [(f"SAKE + refine {r}", r) for r in args.refine]
        core.deform(V, H, T, faces=F, K=K, poles=cfg["poles"])  # warm-up (numba, imports)
        for label, refine in runs:
            t, Z = best_time(lambda: core.deform(V, H, T, faces=F, K=K, poles=cfg["poles"], refine=refine),
                             args.repeat)
            rows.append(_row(name, label, t, measures(V, F, Z, H, T, diag, ring)))
            print(rows[-1], flush=True)
        if igl is None or cfg["poles"]:
            continue
        for iters in args.arap:
            def arap():
                data = igl.ARAPData()
                data.max_iter = iters
                igl.arap_precomputation(V, F.astype(np.int64), 3, H.astype(np.int32), data)
                return igl.arap_solve(T, data, V.copy())

            t, Z = best_time(arap, args.repeat)
            rows.append(_row(name, f"libigl ARAP {iters} it", t, measures(V, F, Z, H, T, diag, ring)))
            print(rows[-1], flush=True)
    if igl is None:
        rows.append("\nlibigl is not installed (`pip install libigl`): ARAP rows skipped.")
    text = "\n".join(rows)
    print("\n" + text)
    if args.out:
        with open(args.out, "w") as fh:
            fh.write(text + "\n")


def _row(case, method, t, m):
    rnd = f"{m['round']:.3f}" if m["round"] is not None else "–"
    return (f"| {case} | {method} | {t:.3f} | {m['handle']:.1e} | {m['edge']:.4f} | {100 * m['volume']:+.1f}% "
            f"| {rnd} |")


if __name__ == "__main__":
    main()
