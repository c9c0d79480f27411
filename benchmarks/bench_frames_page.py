"""Size of the `sake view` page of a frames run: the bunny (10,002 vertices) over 100 frames.

    python benchmarks/bench_frames_page.py [--frames 100] [--out benchmarks/results/frames_page.md]

The frames are a default `sakecli.Deformer`'s: the bottom 8% of the bunny pinned, the top 8% sheared
sideways by 15% of its height over the sequence (benchmarks/bench_deform_motions.py's shear).  The page
is written as `sake view` writes it (sakecli.cli.deform_view.deform_frames_view), and its size is reported
with the share of the frames' block.
"""

import argparse
import os
import tempfile
import time

import numpy as np
from bench_deform_motions import end_groups, load_shape, motion

import sakecli
from sakecli.cli.deform_view import deform_frames_view


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    V, F = load_shape("bunny")
    H, targets = motion(V, "shear", args.frames, 0)
    d = sakecli.Deformer(V, H, faces=F)
    t0 = time.perf_counter()
    frames = np.stack([d.update(T) for T in targets])
    solve = time.perf_counter() - t0
    bottom, top = end_groups(V)
    group = np.r_[np.zeros(bottom.size, int), np.ones(top.size, int)]  # motion's handles: bottom, then top
    fig = deform_frames_view(V, frames, F, H, group, ["bottom", "top"], "bunny, shear")
    with tempfile.TemporaryDirectory() as tmp:
        path = fig.save(os.path.join(tmp, "view.html"))
        size = os.path.getsize(path)
    block = len(fig._page_data["frames"]["positions"])
    text = (
        f"| frames | vertices | page size | frames' block (base64 of gzipped 16-bit coordinates) | per frame |\n"
        f"|---|---|---|---|---|\n"
        f"| {args.frames} | {len(V):,} | {size / 2**20:.1f} MiB | {block / 2**20:.1f} MiB | "
        f"{block / args.frames / 1024:.0f} KiB |\n\n"
        f"(the {args.frames} frames solved by a default Deformer in {solve:.1f} s on a loaded 2-core machine)"
    )
    print(text)
    if args.out:
        with open(args.out, "w") as fh:
            fh.write(text + "\n")


if __name__ == "__main__":
    main()
