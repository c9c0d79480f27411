"""Compare `sakecli.deform` with libigl's ARAP on the bar bend, the bar twist and the bunny.

Not part of the test suite (needs ``pip install libigl``).  Prints a markdown table: wall time,
handle error (max, relative to the bounding-box diagonal), RMS relative edge-length change, volume
change and, on the bar, the mid-section roundness (min / max radius of the ring nearest z = 2).

    python benchmarks/deform_compare.py [--repeat 3] [--refine 20 40] [--out table.md]

Times are the best of ``--repeat`` runs, each from the rest mesh: SAKE includes neighborhoods,
assembly, factorization, eigensolve (and refinement); ARAP includes its precomputation and starts
from the rest pose, as libigl's examples do.

The second table follows the bar's mid-section roundness over the refinement iterations, without
poles, for the surface energy (``w_b = 0``) and with the bending term.  The third plays a
``--frames``-frame motion (each moved group's motion scaled by k / frames, k = 1 .. frames) on the
bunny and the bar bend: a ``sakecli.Deformer`` (setup once, then ``update`` per frame, warm-started
from the previous frame) against libigl's ARAP warm-started from the previous frame (precomputation
once), in the same run; each sequence is played ``--repeat`` times from a fresh setup and every
frame's time is the best of those plays.
"""

import argparse
import copy
import time

import numpy as np

import sakecli
from sakecli.core.deform.mesh import mesh_edges
from sakecli.core.deform.metrics import edge_length_change, mesh_volume, section_roundness
from sakecli.io.mesh import read_geometry
from sakecli.params import DEFORM_PARAMS
from sakecli.run.deform_config import load_deform_config, select_handles
from sakecli.run.store import config_value

FRAME_CASES = (
    ("bunny", "configs/fig14_bunny.yaml", {"poles": 0, "refine": 12}),
    ("bar bend", "configs/fig13_bar_bend.yaml", {"poles": 0, "refine": 12, "weights.bending": 5}),
    ("bar bend + 20 poles", "configs/fig13_bar_bend.yaml", {"poles": 20, "refine": 12}),
)

CASES = (
    ("bar bend", "configs/fig13_bar_bend.yaml", {"poles": 0, "refine": 0}),
    ("bar bend + 20 poles", "configs/fig13_bar_bend.yaml", {"poles": 20, "refine": 0}),
    ("bar bend + bending 5", "configs/fig13_bar_bend.yaml", {"poles": 0, "refine": 0, "weights.bending": 5}),
    (
        "bar bend + 20 poles + bending 5",
        "configs/fig13_bar_bend.yaml",
        {"poles": 20, "refine": 0, "weights.bending": 5},
    ),
    ("bar twist", "configs/fig13_bar_twist.yaml", {"poles": 0, "refine": 0}),
    ("bunny", "configs/fig14_bunny.yaml", {"poles": 0, "refine": 0}),
)


def measures(V, F, Z, H, T, diag, ring):
    edges = mesh_edges(F)
    out = {
        "handle": float(np.linalg.norm(Z[H] - T, axis=1).max() / diag),
        "edge": edge_length_change(V, Z, edges),
        "volume": mesh_volume(Z, F) / mesh_volume(V, F) - 1.0,
    }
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


def _load(path, over):
    cfg = load_deform_config(path, [f"{k}={v}" for k, v in over.items()])
    V, F = read_geometry(cfg["input"])
    return cfg, V, F


def _options(cfg, **extra):
    """The deformation options of a deform config, by their API names (the rows of sakecli/params.py)."""
    return {**{p.name: config_value(cfg, p.key) for p in DEFORM_PARAMS}, **extra}


def single_pose_rows(args, igl):
    rows = [
        "| case | method | time (s) | handle error | edge-length RMS | volume change | mid-section roundness |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, path, over in CASES:
        cfg, V, F = _load(path, over)
        H, T, _ = select_handles(V, cfg["handles"])
        diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
        ring = mid_ring(V, name)
        runs = [("SAKE spectral", 0)] + [(f"SAKE + refine {r}", r) for r in args.refine]
        sakecli.deform(V, H, T, faces=F, **_options(cfg))  # warm-up (numba, imports)
        for label, refine in runs:
            t, Z = best_time(lambda: sakecli.deform(V, H, T, faces=F, **_options(cfg, refine=refine)), args.repeat)
            rows.append(_row(name, label, t, measures(V, F, Z, H, T, diag, ring)))
            print(rows[-1], flush=True)
        if name == "bar bend":
            rows.append(
                _row(
                    name,
                    "exact arc bend, round section (reference)",
                    float("nan"),
                    measures(V, F, arc_bend(V), H, T, diag, ring),
                )
            )
        if igl is None or cfg["poles"] or cfg["weights"]["bending"]:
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
    return rows


def arc_bend(V, length=4.0, angle=120.0):
    """The bar bent along a circular arc of its length turning ``angle`` degrees about y, sections kept."""
    R = length / np.deg2rad(angle)
    t = V[:, 2] / R
    c, s = np.cos(t), np.sin(t)
    # the section point (x, y) rides the arc's normal frame: x along the rotated x axis
    return np.column_stack([R * (1 - c) + V[:, 0] * c, V[:, 1], R * s - V[:, 0] * s])


def roundness_rows(iterations):
    """Mid-section roundness of the bar bend (no poles) over the refinement iterations, per bending weight."""
    cfg, V, F = _load("configs/fig13_bar_bend.yaml", {"poles": 0})
    H, T, _ = select_handles(V, cfg["handles"])
    ring, E = mid_ring(V, "bar"), mesh_edges(F)
    rows = [
        "| bending w_b | " + " | ".join(f"refine {r}" for r in iterations) + " |",
        "|---|" + "---|" * len(iterations),
    ]
    for w_b in (0.0, 1.0, 5.0):
        cells = []
        for r in iterations:
            Z = sakecli.deform(V, H, T, faces=F, **_options(cfg, refine=r, w_b=w_b))
            cells.append(
                f"{section_roundness(Z[ring]):.3f} / {edge_length_change(V, Z, E):.4f} / "
                f"{100 * (mesh_volume(Z, F) / mesh_volume(V, F) - 1):+.1f}%"
            )
        rows.append(f"| {w_b:g} | " + " | ".join(cells) + " |")
        print(rows[-1], flush=True)
    return rows


def frame_targets(V, cfg, frames):
    """Handle targets of each frame k = 1 .. frames: every motion's angle and translation scaled by k / frames."""
    out = []
    for k in range(1, frames + 1):
        groups = copy.deepcopy(cfg["handles"])
        for g in groups:
            if "motion" in g:
                g["motion"]["angle"] *= k / frames
                g["motion"]["translate"] = g["motion"]["translate"] * (k / frames)
        out.append(select_handles(V, groups)[1])
    return out


def frame_rows(frames, igl, repeat):
    rows = [
        "| case | method | setup (s) | per-frame time mean / max (s) | largest handle error | "
        "edge-length RMS, last frame | frames with RMS > ARAP-50's (largest ratio) | volume change, last | "
        "roundness, last |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, path, over in FRAME_CASES:
        cfg, V, F = _load(path, over)
        H, _, _ = select_handles(V, cfg["handles"])
        diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
        ring = mid_ring(V, name)
        targets = frame_targets(V, cfg, frames)
        runs = {}
        sakecli.Deformer(V, H, faces=F, **_options(cfg)).update(targets[0])  # warm-up (numba, imports)

        def sake_setup():
            deformer = sakecli.Deformer(V, H, faces=F, **_options(cfg))
            deformer.refiner  # noqa: B018 (the refinement's factorization belongs to the setup)
            return deformer.update

        runs["SAKE Deformer"] = _best_play(sake_setup, targets, repeat)
        if igl is not None and not cfg["poles"]:
            for iters in (10, 50):

                def arap_setup(iters=iters):
                    data = igl.ARAPData()
                    data.max_iter = iters
                    igl.arap_precomputation(V, F.astype(np.int64), 3, H.astype(np.int32), data)
                    state = {"U": V.copy()}

                    def step(T):
                        state["U"] = igl.arap_solve(T, data, state["U"])
                        return state["U"]

                    return step

                runs[f"libigl ARAP {iters} it, warm"] = _best_play(arap_setup, targets, repeat)
        reference = runs.get("libigl ARAP 50 it, warm")
        for method, (setup, times, poses) in runs.items():
            m = [measures(V, F, Z, H, T, diag, ring) for Z, T in zip(poses, targets)]
            rms = np.array([x["edge"] for x in m])
            worse = "–"
            if reference is not None:
                ref = np.array([measures(V, F, Z, H, T, diag, None)["edge"] for Z, T in zip(reference[2], targets)])
                worse = f"{int(np.sum(rms > ref))} ({np.max(rms / ref):.3f})"
            rnd = f"{m[-1]['round']:.3f}" if m[-1]["round"] is not None else "–"
            rows.append(
                f"| {name} | {method} | {setup:.3f} | {np.mean(times):.3f} / {np.max(times):.3f} | "
                f"{max(x['handle'] for x in m):.1e} | {rms[-1]:.4f} | {worse} | "
                f"{100 * m[-1]['volume']:+.1f}% | {rnd} |"
            )
            print(rows[-1], flush=True)
    return rows


def _best_play(setup, targets, repeat):
    """(setup seconds, per-frame seconds, poses): the whole sequence played ``repeat`` times from a fresh setup,
    each time the best of the repeats (the poses are the same every time)."""
    best_setup, best = np.inf, np.full(len(targets), np.inf)
    for _ in range(repeat):
        t0 = time.perf_counter()
        step = setup()
        best_setup = min(best_setup, time.perf_counter() - t0)
        poses = []
        for f, T in enumerate(targets):
            t0 = time.perf_counter()
            poses.append(np.array(step(T)))
            best[f] = min(best[f], time.perf_counter() - t0)
    return best_setup, best, poses


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--refine", type=int, nargs="*", default=[20, 40])
    ap.add_argument("--arap", type=int, nargs="*", default=[10, 50, 200])
    ap.add_argument("--iterations", type=int, nargs="*", default=[0, 10, 20, 50, 100, 200])
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--only", choices=["single", "roundness", "frames"], default=None)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    try:
        import igl
    except ImportError:
        igl = None
    parts = []
    if args.only in (None, "single"):
        parts.append(single_pose_rows(args, igl))
    if args.only in (None, "roundness"):
        parts.append(roundness_rows(args.iterations))
    if args.only in (None, "frames"):
        parts.append(frame_rows(args.frames, igl, args.repeat))
    if igl is None:
        parts.append(["libigl is not installed (`pip install libigl`): ARAP rows skipped."])
    text = "\n\n".join("\n".join(rows) for rows in parts)
    print("\n" + text)
    if args.out:
        with open(args.out, "w") as fh:
            fh.write(text + "\n")


def _row(case, method, t, m):
    rnd = f"{m['round']:.3f}" if m["round"] is not None else "–"
    return (
        f"| {case} | {method} | {'–' if np.isnan(t) else f'{t:.3f}'} | {m['handle']:.1e} | {m['edge']:.4f} | {100 * m['volume']:+.1f}% "
        f"| {rnd} |"
    )


if __name__ == "__main__":
    main()
