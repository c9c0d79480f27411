"""Write every synthetic dataset of the paper as an HDF5 data file.

Each file holds ``X`` (n x D), the ground truth ``U`` (n x d) and the
generator's name and parameters as attributes (``generator``, ``params`` as
JSON, and one attribute per parameter). The spherical cap (Fig. 4) also holds
its triangles ``faces`` and the exact geodesic distances ``geodesic`` (n x n).

    python data_scripts/make_synthetic.py [--out data/synthetic]

Use a file in a config with ``data: {path: data/synthetic/fig05_swiss_roll_irregular.h5}``.
"""

import argparse
import inspect
import json
import os

import h5py
import numpy as np

from sakecli.data import generators

#: file stem -> (generator, parameters); the same generators back ``data.generator`` in configs/
DATASETS = {
    "fig02_flat_patch": ("flat_patch", {"n": 2000, "seed": 0}),
    "fig03_s_shape_hole": ("s_shape_hole", {"n": 2000, "seed": 0}),
    "fig04_spherical_cap": ("spherical_cap", {"n_rings": 12}),
    "fig05_swiss_roll_irregular": ("swiss_roll_irregular", {"n": 1500, "seed": 0}),
    "fig06_two_bumps": ("two_bumps", {"n_side": 40}),
    "fig07_swiss_roll_sparse_noise": ("swiss_roll_sparse_noise", {"n": 2000, "seed": 0}),
    "fig08_swiss_roll_gaussian_noise": ("swiss_roll_gaussian_noise", {"n": 2000, "seed": 0}),
    "fig10_s_shape_variable_density": ("s_shape_variable_density", {"n": 2000, "seed": 0}),
    "fig15_s_curve_2d": ("s_curve_2d", {"n": 1000, "seed": 0, "width": 0.2}),
    "bent_box_r5": ("bent_box", {"n": 3000, "seed": 0}),
    "helix": ("helix", {"n": 500, "seed": 0}),
}


def full_params(fn, params):
    """The generator's parameters with its defaults filled in (JSON-able)."""
    out = {}
    for name, p in inspect.signature(fn).parameters.items():
        value = params.get(name, p.default)
        out[name] = np.asarray(value).tolist() if isinstance(value, (tuple, list, np.ndarray)) else value
    return out


def write_dataset(path, name, params):
    fn = getattr(generators, name)
    X, U = fn(**params)
    allp = full_params(fn, params)
    tmp = path + ".tmp"
    with h5py.File(tmp, "w") as f:
        f.create_dataset("X", data=X)
        f.create_dataset("U", data=U)
        f.attrs["generator"] = name
        f.attrs["params"] = json.dumps(allp, sort_keys=True)
        for key, value in allp.items():
            f.attrs[key] = np.asarray(value)
        if name == "spherical_cap":
            V, F, geodesic = generators.spherical_cap_mesh(allp["n_rings"], allp["theta_max"], allp["radius"])
            f.create_dataset("faces", data=F)
            f.create_dataset("geodesic", data=geodesic())
    os.replace(tmp, path)
    return X.shape, U.shape


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=os.path.join("data", "synthetic"), help="output folder")
    ap.add_argument("--only", nargs="*", help="file stems to write (default: all)")
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    for stem, (name, params) in DATASETS.items():
        if args.only and stem not in args.only:
            continue
        path = os.path.join(args.out, stem + ".h5")
        xs, us = write_dataset(path, name, params)
        print(f"{path}: X {xs[0]} x {xs[1]}, U {us[0]} x {us[1]} ({name})")


if __name__ == "__main__":
    main()
