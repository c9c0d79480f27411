"""Render the faces stand-in: 698 grayscale 64 x 64 images of a shaded head.

The head mesh (sakecli/data/meshes/head.off) is seen from random (pan, tilt)
camera poses and lit by one directional light of random azimuth. Writes

    OUT/face_000.png ... face_697.png   8-bit grayscale, in random order
    OUT/truth.npy                         (698, 2) (pan, tilt) in degrees, the ground truth
    OUT/params.npy                        (698, 3) (pan, tilt, light azimuth) in degrees
    OUT/params.json                       the rendering parameters

    python data_scripts/make_faces.py [--out data/faces] [--n 698] [--seed 0]
"""

import argparse
import json
import os

import imageio.v3 as iio
import numpy as np

from paper.render import faces_images

DEFAULTS = {
    "n": 698,
    "seed": 0,
    "size": 64,
    "pan_range": [-45.0, 45.0],
    "tilt_range": [-30.0, 30.0],
    "light_range": [-5.0, 5.0],
    "light_elevation": 20.0,
    "zoom": 0.92,
    "head_centre": [0.0, 0.0, 0.0],
}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=os.path.join("data", "faces"))
    ap.add_argument("--n", type=int, default=DEFAULTS["n"])
    ap.add_argument("--seed", type=int, default=DEFAULTS["seed"])
    ap.add_argument("--size", type=int, default=DEFAULTS["size"])
    ap.add_argument(
        "--light-range",
        type=float,
        nargs=2,
        default=DEFAULTS["light_range"],
        metavar=("LO", "HI"),
        help="light azimuth range in degrees",
    )
    args = ap.parse_args(argv)
    params = dict(DEFAULTS, n=args.n, seed=args.seed, size=args.size, light_range=list(args.light_range))
    images, poses = faces_images(**{k: tuple(v) if isinstance(v, list) else v for k, v in params.items()})
    os.makedirs(args.out, exist_ok=True)
    for name in os.listdir(args.out):  # a rerun with fewer images must not leave stale ones
        if name.startswith("face_") and name.endswith(".png"):
            os.remove(os.path.join(args.out, name))
    width = len(str(args.n - 1))
    for i, img in enumerate(images):
        iio.imwrite(os.path.join(args.out, f"face_{i:0{width}d}.png"), np.round(img * 255).astype(np.uint8))
    np.save(os.path.join(args.out, "truth.npy"), poses[:, :2])
    np.save(os.path.join(args.out, "params.npy"), poses)
    with open(os.path.join(args.out, "params.json"), "w") as fh:
        json.dump(dict(params, columns=["pan_deg", "tilt_deg", "light_azimuth_deg"]), fh, indent=1)
    print(f"{args.out}: {args.n} images {args.size} x {args.size}, truth (pan, tilt) in truth.npy")


if __name__ == "__main__":
    main()
