"""Render the light-stage stand-in: one static scene lit from 221 directions, 608 x 456 RGB.

A figure of ellipsoids (an armoured knight with shield and sword) is ray cast
once; each image shades it (Lambert + Blinn-Phong) for one light direction of
a Fibonacci spiral over a cap of half-angle 110 degrees around the camera axis
(a large part of the sphere of lights). Images are written in random order:

    OUT/light_000.png ... light_220.png   8-bit RGB, width 608, height 456
    OUT/truth.npy                          (221, 2) light (azimuth, elevation) in degrees
    OUT/lights.npy                         (221, 3) unit light directions (camera looks down -z)
    OUT/params.json                        the rendering parameters

    python data_scripts/make_lightstage.py [--out data/lightstage] [--width 608 --height 456]
"""

import argparse
import json
import os

import imageio.v3 as iio
import numpy as np

from paper.render import light_angles, lightstage_images


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=os.path.join("data", "lightstage"))
    ap.add_argument("--n", type=int, default=221)
    ap.add_argument("--width", type=int, default=608)
    ap.add_argument("--height", type=int, default=456)
    ap.add_argument("--theta-max", type=float, default=110.0, help="cap half-angle of the lights, degrees")
    ap.add_argument("--seed", type=int, default=0, help="seed of the image order")
    args = ap.parse_args(argv)
    lights, images = lightstage_images(args.n, args.width, args.height, args.theta_max, args.seed)
    os.makedirs(args.out, exist_ok=True)
    for name in os.listdir(args.out):
        if name.startswith("light_") and name.endswith(".png"):
            os.remove(os.path.join(args.out, name))
    width = len(str(args.n - 1))
    for i, img in enumerate(images):
        iio.imwrite(os.path.join(args.out, f"light_{i:0{width}d}.png"), np.round(img * 255).astype(np.uint8))
    np.save(os.path.join(args.out, "truth.npy"), light_angles(lights))
    np.save(os.path.join(args.out, "lights.npy"), lights)
    with open(os.path.join(args.out, "params.json"), "w") as fh:
        json.dump(
            {
                "n": args.n,
                "width": args.width,
                "height": args.height,
                "theta_max_deg": args.theta_max,
                "seed": args.seed,
                "truth_columns": ["light_azimuth_deg", "light_elevation_deg"],
            },
            fh,
            indent=1,
        )
    print(f"{args.out}: {args.n} images {args.width} x {args.height} RGB, truth (azimuth, elevation) in truth.npy")


if __name__ == "__main__":
    main()
