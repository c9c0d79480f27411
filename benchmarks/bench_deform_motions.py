"""Motion suite: a `sakecli.Deformer` at its defaults against warm libigl ARAP-10/50/200, frame by frame.

Not part of the test suite (needs ``pip install libigl``).  Every motion is a sequence of handle targets
played through one ``Deformer(V, H, faces=F)`` (setup once, then ``update`` per frame) and through
libigl's ARAP with 10, 50 and 200 iterations, each warm-started from its own previous frame
(``arap_precomputation`` once), in lockstep: frame k is solved by all four before frame k + 1, so that
the machine's load falls on all of them alike.  Per frame: time, edge-length RMS (of the mesh's edges
against the rest mesh), volume change, largest handle error (over the bounding-box diagonal).

    python benchmarks/bench_deform_motions.py [--seed 0] [--frames 6] [--out FILE] [--shapes ...]
        [--motions ...] [--option refine=20 ...]

Shapes: the bunny (10,002 vertices, data/meshes/bunny10k.obj), the bar as a tube (3,314 vertices,
data/meshes/bar.off), a thin plate (a capped cylinder flattened to 8% of its width: 2,282 vertices, generated),
the camel (9,770 vertices, data/meshes/camel.off: an animal with four legs, a neck and a head; with
``K=20`` as in configs/fig14_camel.yaml, since 12 nearest neighbours split its tail tip off).
Motions, each over ``--frames`` frames (s = k / frames), with the bottom 8% of the shape's long axis
pinned and its top 8% moved unless said otherwise:

- shear: the top translated across the long axis (along the thinnest one) by 15% of the length x s;
- twist: the top rotated 90 degrees x s about the long axis;
- bend: the top rotated 60 degrees x s about the middle axis through its centre (the plate bends out
  of its plane);
- stretch: the top translated along the long axis by 10% of the length x s;
- wander: the top on a random walk (steps of 2% of the diagonal and 3 degrees about a random axis per
  frame; ``--seed``);
- jump: the shear's first half of the frames at a quarter of its size, then the top jumps by 30% of the
  diagonal across the long axis and stays there;
- groups: six handle groups (the vertices within 6% of the diagonal of six farthest-point samples)
  each on its own random walk (1.5% of the diagonal per frame; ``--seed``), nothing pinned but them;
- point set: the bunny's vertices without faces under the shear (SAKE's refinement then uses the
  nearest-neighbour pairs; its edge-length RMS is still measured on the mesh's edges; ARAP, which needs
  the faces, runs on the mesh as the reference).

The table reports per sequence: the median per-frame time of each method, SAKE's over ARAP-10's
(the ratio of medians, same run), the worst frame's edge-length RMS of SAKE over ARAP-50's (the largest
per-frame ratio), the largest |volume change| and the largest handle error.
"""

import argparse
import json
import os
import platform
import time

import numpy as np

import sakecli
from sakecli.core.deform import inputs as deform_inputs
from sakecli.core.deform.mesh import bar_mesh, mesh_edges
from sakecli.core.deform.metrics import edge_length_change, mesh_volume, section_roundness
from sakecli.io.mesh import read_geometry

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MESHES = os.path.join(ROOT, "data", "meshes")
SHAPES = ("bunny", "tube", "plate", "camel")
MOTIONS = ("shear", "twist", "bend", "stretch", "wander", "jump", "groups")
ARAP_ITERATIONS = (10, 50, 200)
#: Deformer options a shape needs beyond the defaults: 12 nearest neighbours leave the camel's tail tip in
#: pieces of its own (the neighbourhood check refuses it), so the camel takes configs/fig14_camel.yaml's K
SHAPE_OPTIONS = {"camel": {"K": 20}}


def load_shape(name):
    """(V, F) of a shape of the suite."""
    if name == "bunny":
        return read_geometry(os.path.join(MESHES, "bunny10k.obj"))
    if name == "tube":
        return read_geometry(os.path.join(MESHES, "bar.off"))
    if name == "camel":
        return read_geometry(os.path.join(MESHES, "camel.off"))
    if name == "plate":
        V, F = bar_mesh(segments=40)
        return V * [1.0, 0.08, 1.0], F
    raise ValueError(name)


def axes(V):
    """(long, middle, thin) axis indices by bounding-box extent."""
    order = np.argsort(V.max(axis=0) - V.min(axis=0))
    return int(order[2]), int(order[1]), int(order[0])


def unit(k):
    e = np.zeros(3)
    e[k] = 1.0
    return e


def end_groups(V, fraction=0.08):
    """(bottom, top) vertex indices: the first and last ``fraction`` of the long axis."""
    long, _, _ = axes(V)
    lo, hi = V[:, long].min(), V[:, long].max()
    length = hi - lo
    return np.flatnonzero(V[:, long] <= lo + fraction * length), np.flatnonzero(V[:, long] >= hi - fraction * length)


def farthest_points(V, count, seed):
    rng = np.random.default_rng(seed)
    chosen = [int(rng.integers(len(V)))]
    d = np.linalg.norm(V - V[chosen[0]], axis=1)
    for _ in range(count - 1):
        chosen.append(int(np.argmax(d)))
        d = np.minimum(d, np.linalg.norm(V - V[chosen[-1]], axis=1))
    return chosen


def random_rotation_step(rng, degrees):
    axis = rng.normal(size=3)
    return deform_inputs.rotation_matrix(axis, degrees)


def motion(V, name, frames, seed):
    """(H, [T_1 .. T_frames]) handle indices and per-frame targets of a motion of the suite."""
    long, mid, thin = axes(V)
    lo, hi = V.min(axis=0), V.max(axis=0)
    length = hi[long] - lo[long]
    diag = float(np.linalg.norm(hi - lo))
    rng = np.random.default_rng(seed)
    if name == "groups":
        centres = farthest_points(V, 6, seed)
        groups = []
        taken = np.zeros(len(V), bool)
        for c in centres:
            g = np.flatnonzero((np.linalg.norm(V - V[c], axis=1) <= 0.06 * diag) & ~taken)
            taken[g] = True
            groups.append(g)
        H = np.concatenate(groups)
        offsets = [np.zeros(3) for _ in groups]
        rotations = [np.eye(3) for _ in groups]
        out = []
        for _ in range(frames):
            T = []
            for g, (idx) in enumerate(groups):
                offsets[g] = offsets[g] + rng.normal(size=3) / np.sqrt(3) * 0.015 * diag
                rotations[g] = random_rotation_step(rng, 2.0) @ rotations[g]
                c = V[idx].mean(axis=0)
                T.append((V[idx] - c) @ rotations[g].T + c + offsets[g])
            out.append(np.vstack(T))
        return H, out
    bottom, top = end_groups(V)
    H = np.r_[bottom, top]
    top_centre = V[top].mean(axis=0)
    out = []
    offset, rot = np.zeros(3), np.eye(3)
    for k in range(1, frames + 1):
        s = k / frames
        if name == "shear":
            moved = V[top] + 0.15 * length * s * unit(thin)
        elif name == "twist":
            moved = deform_inputs.rigid_motion(V[top], unit(long), 90 * s, top_centre)
        elif name == "bend":
            moved = deform_inputs.rigid_motion(V[top], unit(mid), 60 * s, top_centre)
        elif name == "stretch":
            moved = V[top] + 0.10 * length * s * unit(long)
        elif name == "wander":
            offset = offset + rng.normal(size=3) / np.sqrt(3) * 0.02 * diag
            rot = random_rotation_step(rng, 3.0) @ rot
            moved = (V[top] - top_centre) @ rot.T + top_centre + offset
        elif name == "jump":
            half = frames // 2
            moved = V[top] + (
                0.25 * 0.15 * length * min(k, half) / half * unit(thin) if k <= half else 0.30 * diag * unit(thin)
            )
        else:
            raise ValueError(name)
        out.append(np.vstack([V[bottom], moved]))
    return H, out


def measures(V, F, E, Z, H, T, diag, v0):
    return {
        "rms": edge_length_change(V, Z, E),
        "volume": mesh_volume(Z, F) / v0 - 1.0,
        "handle": float(np.linalg.norm(Z[H] - T, axis=1).max() / diag),
    }


def play(V, F, H, targets, igl, options, point_set=False, arap=ARAP_ITERATIONS):
    """Every method over the frames in lockstep. Returns {method: {setup, seconds[], poses[]}}."""
    methods = {}
    t0 = time.perf_counter()
    deformer = sakecli.Deformer(V, H, faces=None if point_set else F, **options)
    deformer.refiner  # noqa: B018 (the refinement's factorization belongs to the setup)
    steps = {"SAKE": deformer.update}
    methods["SAKE"] = {"setup": time.perf_counter() - t0}
    if igl is not None:
        for iters in arap:
            t0 = time.perf_counter()
            data = igl.ARAPData()
            data.max_iter = iters
            igl.arap_precomputation(V, F.astype(np.int64), 3, H.astype(np.int32), data)
            state = {"U": V.copy()}

            def step(T, data=data, state=state):
                state["U"] = igl.arap_solve(T, data, state["U"])
                return state["U"]

            steps[f"ARAP-{iters}"] = step
            methods[f"ARAP-{iters}"] = {"setup": time.perf_counter() - t0}
    for m in methods.values():
        m["seconds"], m["poses"] = [], []
    starts, iterations = [], []
    for T in targets:
        for name, step in steps.items():
            t0 = time.perf_counter()
            Z = np.array(step(T))
            methods[name]["seconds"].append(time.perf_counter() - t0)
            methods[name]["poses"].append(Z)
        starts.append(deformer.info.get("start", "spectral"))
        iterations.append(deformer.info.get("iterations"))
    methods["SAKE"]["starts"] = starts
    methods["SAKE"]["iterations"] = iterations
    return methods


def tube_roundness(V, Z):
    """min / max radius of the ring of vertices nearest the middle of the tube (None off the tube)."""
    zc = V[np.argmin(np.abs(V[:, 2] - 2.0)), 2]
    ring = np.flatnonzero((np.abs(V[:, 2] - zc) < 1e-9) & (np.linalg.norm(V[:, :2], axis=1) > 0.49))
    return section_roundness(Z[ring]) if ring.size > 8 else None


def sequence_row(shape, motion_name, V, F, H, targets, methods):
    E = mesh_edges(F)
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    v0 = mesh_volume(V, F)
    stats = {}
    for name, m in methods.items():
        per = [measures(V, F, E, Z, H, T, diag, v0) for Z, T in zip(m["poses"], targets)]
        stats[name] = {
            "median_s": float(np.median(m["seconds"])),
            "setup_s": m["setup"],
            "seconds": [float(x) for x in m["seconds"]],
            "rms": [p["rms"] for p in per],
            "volume": [p["volume"] for p in per],
            "handle": [p["handle"] for p in per],
        }
        if shape == "tube":
            stats[name]["roundness_last"] = tube_roundness(V, m["poses"][-1])
    stats["SAKE"]["starts"] = methods["SAKE"]["starts"]
    stats["SAKE"]["iterations"] = methods["SAKE"]["iterations"]
    return {
        "shape": shape,
        "motion": motion_name,
        "n": int(len(V)),
        "h": int(len(H)),
        "frames": len(targets),
        "stats": stats,
    }


def verdict(row):
    s = row["stats"]
    sake = s["SAKE"]
    out = {"time_ratio": None, "rms_ratio": None}
    if "ARAP-10" in s:
        out["time_ratio"] = sake["median_s"] / s["ARAP-10"]["median_s"]
    if "ARAP-50" in s:
        out["rms_ratio"] = float(np.max(np.array(sake["rms"]) / np.array(s["ARAP-50"]["rms"])))
    return out


def table(rows):
    lines = [
        "| shape | motion | n | frames (spectral starts) | SAKE median ms | ARAP-10 / 50 / 200 median ms | "
        "time SAKE / ARAP-10 | slowest frame ms SAKE / ARAP-10 | SAKE iterations per frame | worst-frame RMS: SAKE / ARAP-10 / 50 / 200 | RMS SAKE / ARAP-50 (worst frame) | "
        "max abs volume change SAKE / ARAP-50 | max handle error SAKE | tube roundness, last: SAKE / ARAP-50 |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        s, v = row["stats"], verdict(row)
        sake = s["SAKE"]
        arap = [s.get(f"ARAP-{i}") for i in ARAP_ITERATIONS]
        times = " / ".join("–" if a is None else f"{1000 * a['median_s']:.0f}" for a in arap)
        worst = " / ".join(f"{max(m['rms']):.4f}" if m else "–" for m in [sake] + arap)
        spectral = sum(1 for x in sake["starts"] if x == "spectral")
        tr = "–" if v["time_ratio"] is None else f"{v['time_ratio']:.2f}"
        rr = "–" if v["rms_ratio"] is None else f"{v['rms_ratio']:.3f}"
        slowest = f"{1000 * max(sake['seconds']):.0f}" + (f" / {1000 * max(arap[0]['seconds']):.0f}" if arap[0] else "")
        its = " ".join(str(i) for i in sake.get("iterations", []))
        vol = f"{100 * max(abs(x) for x in sake['volume']):.1f}%"
        if arap[1]:
            vol += f" / {100 * max(abs(x) for x in arap[1]['volume']):.1f}%"
        rnd = "–"
        if sake.get("roundness_last") is not None:
            rnd = f"{sake['roundness_last']:.2f}" + (f" / {arap[1]['roundness_last']:.2f}" if arap[1] else "")
        lines.append(
            f"| {row['shape']} | {row['motion']} | {row['n']} | {row['frames']} ({spectral}) | "
            f"{1000 * sake['median_s']:.0f} | {times} | {tr} | {slowest} | {its} | {worst} | {rr} | {vol} | "
            f"{max(sake['handle']):.1e} | {rnd} |"
        )
    return lines


def single_pose_rows(igl, repeat=3):
    """One pose from scratch on the bunny (configs/fig14_bunny.yaml's handles: base pinned, ears tilted 30
    degrees): ``sakecli.deform`` at its defaults against libigl's precomputation plus ARAP-10 from the rest
    pose, each the best of ``repeat`` after a warm-up, in one run."""
    from sakecli.run.deform_config import load_deform_config, select_handles

    cfg = load_deform_config(os.path.join(ROOT, "configs", "fig14_bunny.yaml"), [])
    V, F = read_geometry(cfg["input"])
    H, T, _ = select_handles(V, cfg["handles"])
    E = mesh_edges(F)
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    v0 = mesh_volume(V, F)
    runs = [
        ("sakecli.deform, defaults (spectral)", lambda: sakecli.deform(V, H, T, faces=F)),
        ("sakecli.deform, refine=10", lambda: sakecli.deform(V, H, T, faces=F, refine=10)),
    ]
    if igl is not None:
        for iters in (10, 50):

            def arap(iters=iters):
                data = igl.ARAPData()
                data.max_iter = iters
                igl.arap_precomputation(V, F.astype(np.int64), 3, H.astype(np.int32), data)
                return igl.arap_solve(T, data, V.copy())

            runs.append((f"libigl precomputation + ARAP-{iters}", arap))
    lines = [
        "| one pose from scratch (bunny, fig14) | best time (s) | edge-length RMS | volume change | handle error |",
        "|---|---|---|---|---|",
    ]
    for label, fn in runs:
        fn()  # warm-up
        best = np.inf
        for _ in range(repeat):
            t0 = time.perf_counter()
            Z = fn()
            best = min(best, time.perf_counter() - t0)
        m = measures(V, F, E, np.asarray(Z), H, T, diag, v0)
        lines.append(f"| {label} | {best:.3f} | {m['rms']:.4f} | {100 * m['volume']:+.1f}% | {m['handle']:.1e} |")
        print(lines[-1], flush=True)
    return lines


def _libigl_version(igl):
    if igl is None:
        return "absent"
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("libigl")
    except PackageNotFoundError:
        return "(version unknown)"


def parse_options(pairs):
    out = {}
    for pair in pairs:
        key, value = pair.split("=", 1)
        out[key] = float(value) if "." in value or "e" in value else int(value)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0, help="seed of the wandering path and the handle groups")
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--shapes", nargs="*", default=list(SHAPES), choices=SHAPES)
    ap.add_argument(
        "--motions", nargs="*", default=list(MOTIONS) + ["point set"], choices=list(MOTIONS) + ["point set"]
    )
    ap.add_argument("--option", nargs="*", default=[], help="Deformer options other than the defaults, key=value")
    ap.add_argument("--arap", type=int, nargs="*", default=list(ARAP_ITERATIONS))
    ap.add_argument("--out", default=None, help="markdown file for the table (a .json beside it holds every frame)")
    ap.add_argument(
        "--single",
        action="store_true",
        help="only the one-pose table (sakecli.deform against libigl precomputation + ARAP-10 on the bunny)",
    )
    args = ap.parse_args()
    try:
        import igl
    except ImportError:
        igl = None
    if args.single:
        text = "\n".join(single_pose_rows(igl))
        print("\n" + text)
        if args.out:
            with open(args.out, "w") as fh:
                fh.write(text + "\n")
        return
    options = parse_options(args.option)
    V0, F0 = load_shape("tube")
    H0 = np.concatenate(end_groups(V0))
    sakecli.Deformer(V0, H0, faces=F0, refine=2).update(V0[H0])  # warm-up (numba, imports)
    rows = []
    t_all = time.perf_counter()
    for shape in args.shapes:
        V, F = load_shape(shape)
        for name in args.motions:
            if name == "point set" and shape != "bunny":
                continue
            H, targets = motion(V, "shear" if name == "point set" else name, args.frames, args.seed)
            methods = play(
                V,
                F,
                H,
                targets,
                igl,
                {**SHAPE_OPTIONS.get(shape, {}), **options},
                point_set=name == "point set",
                arap=args.arap,
            )
            rows.append(sequence_row(shape, name, V, F, H, targets, methods))
            print(table(rows)[-1], flush=True)
    total = time.perf_counter() - t_all
    load = os.getloadavg() if hasattr(os, "getloadavg") else None
    text = "\n".join(table(rows))
    header = (
        f"seed {args.seed}, {args.frames} frames per motion, Deformer options: "
        f"{options or 'the defaults'}; libigl {_libigl_version(igl)}; "
        f"{platform.machine()}, {os.cpu_count()} cores, load average {load[0]:.1f} at the end; "
        f"{total:.0f} s in all"
    )
    print("\n" + header + "\n\n" + text)
    if args.out:
        with open(args.out, "w") as fh:
            fh.write(header + "\n\n" + text + "\n")
        with open(os.path.splitext(args.out)[0] + ".json", "w") as fh:
            json.dump({"header": header, "rows": rows}, fh)


if __name__ == "__main__":
    main()
