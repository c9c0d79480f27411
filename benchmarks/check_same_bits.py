"""Do two versions of sakecli give the same bits? Every shipped config, the estimator's cases, every deform config.

Runs each case once with this working tree and once with the commit named by ``--against`` (unpacked by
``git archive`` into a temporary folder), each in its own interpreter, and compares every dataset of every
HDF5 artifact, every attribute but the provenance (time, code fingerprints, version, paths), the deformed
meshes and frames byte for byte, and the estimator's embeddings bit for bit.

    python benchmarks/check_same_bits.py --against eeffca1          # the configs shrunk as the tests shrink them
    python benchmarks/check_same_bits.py --against eeffca1 --full   # the configs as shipped (long)

Exit status 0 when every case agrees, 1 when one differs (each difference is printed).
"""

import argparse
import glob
import json
import os
import shutil
import subprocess
import sys
import tempfile

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)
# the configs shrunk as the tests shrink them, and the tests' small image folders
from tests.run.test_shipped_configs import IMAGE_FOLDERS, SMALLER, blob_images  # noqa: E402

#: the estimator's cases: (name, generator, its arguments, SAKE parameters)
ESTIMATOR_CASES = [
    ("defaults", "swiss_roll", {"n": 700, "seed": 0}, {}),
    ("graph.k", "swiss_roll", {"n": 700, "seed": 0}, {"n_neighbors": 12}),
    ("neighborhoods.K", "swiss_roll", {"n": 700, "seed": 0}, {"n_geodesic_neighbors": 30}),
    ("landmarks", "swiss_roll", {"n": 1500, "seed": 1}, {"landmarks": 400}),
    ("3-D box", "rolled_box", {"n": 2000, "seed": 1}, {"n_components": 3}),
    ("noisy roll", "swiss_roll", {"n": 1200, "seed": 2, "noise": 0.3}, {}),
]

#: attributes that record where, when, how fast and by which code an artifact was made, not what it holds (the
#: checksum covers the timings; every other entry it covers is compared one by one)
PROVENANCE = {"_config_hash", "_inputs", "_version", "_checksum", "timings", "seconds", "frame_hashes"}
#: datasets of seconds measured
TIMINGS = {"frame_seconds"}

WORKER = r"""
import json, os, sys
import numpy as np
from sakecli import SAKE
from sakecli.data import generators as gen
cases, out = json.loads(sys.argv[1]), sys.argv[2]
for name, generator, args, params in cases:
    X, _ = getattr(gen, generator)(**args)
    Z = SAKE(**params).fit_transform(X)
    np.save(os.path.join(out, name.replace(" ", "_").replace("/", "_") + ".npy"), Z)
"""


def unpack(commit, folder):
    """The tree of ``commit`` in ``folder`` (git archive)."""
    os.makedirs(folder)
    archive = subprocess.run(["git", "-C", REPO, "archive", commit], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", folder], input=archive, check=True)


def layout(tree, root, full):
    """configs/ and data/ of ``tree`` copied under ``root``, with image folders beside them."""
    shutil.copytree(os.path.join(tree, "configs"), os.path.join(root, "configs"))
    meshes = os.path.join(tree, "data", "meshes")
    if os.path.isdir(meshes):
        shutil.copytree(meshes, os.path.join(root, "data", "meshes"))
    for sub in IMAGE_FOLDERS.values():
        source = os.path.join(REPO, "data", sub)
        if full and os.path.isdir(source):
            shutil.copytree(source, os.path.join(root, "data", sub))
        else:
            blob_images(os.path.join(root, "data", sub), 120)


def run_tree(tree, root, full, log):
    """Every config and estimator case with the code of ``tree``; the outputs land under ``root``."""
    import yaml

    env = dict(os.environ, PYTHONPATH=tree, NUMBA_CACHE_DIR=os.path.join(root, ".numba"))
    layout(tree, root, full)
    for path in sorted(glob.glob(os.path.join(root, "configs", "*.yaml"))):
        name = os.path.basename(path)
        with open(path) as fh:
            command = "deform" if "input" in yaml.safe_load(fh) else "run"
        sets = [] if full else [a for o in SMALLER.get(name, []) for a in ("--set", o)]
        res = subprocess.run(
            [sys.executable, "-m", "sakecli", command, path, "-q", *sets], env=env, capture_output=True, text=True
        )
        log(f"  {name}: sake {command} exit {res.returncode}")
        if res.returncode:
            log(res.stderr[-1500:])
    out = os.path.join(root, "estimator")
    os.makedirs(out)
    res = subprocess.run(
        [sys.executable, "-c", WORKER, json.dumps(ESTIMATOR_CASES), out], env=env, capture_output=True, text=True
    )
    log(f"  estimator cases: exit {res.returncode}")
    if res.returncode:
        log(res.stderr[-1500:])


def _h5_items(path, root):
    """{name: (kind, value)} of every dataset and non-provenance attribute of an HDF5 file (paths under
    ``root`` written relative to it)."""
    import h5py

    items = {}
    with h5py.File(path, "r") as f:

        def visit(name, obj):
            if isinstance(obj, h5py.Dataset) and name not in TIMINGS:
                items[name] = ("dataset", obj[()])
            for key, value in obj.attrs.items():
                if key not in PROVENANCE:
                    if isinstance(value, bytes):
                        value = value.decode(errors="replace")
                    if isinstance(value, str):
                        value = value.replace(root, "<root>")
                    items[f"{name}@{key}"] = ("attr", value)

        visit("/", f)
        f.visititems(visit)
    return items


def _same(a, b):
    a, b = np.asarray(a), np.asarray(b)
    if a.dtype != b.dtype or a.shape != b.shape:
        return False
    if a.dtype.kind == "f":
        return a.tobytes() == b.tobytes()
    return np.array_equal(a, b)


def compare(old_root, new_root):
    """The differences between the two output trees, as lines."""
    diffs, compared = [], 0
    skip = (".numba", "configs", "data")
    for dirpath, dirnames, filenames in os.walk(new_root):
        dirnames[:] = [d for d in dirnames if not (dirpath == new_root and d in skip) and d != ".sake-cache"]
        for name in filenames:
            new = os.path.join(dirpath, name)
            rel = os.path.relpath(new, new_root)
            old = os.path.join(old_root, rel)
            if not os.path.exists(old):
                diffs.append(f"{rel}: only in this tree")
                continue
            compared += 1
            if name.endswith(".h5"):
                a, b = _h5_items(old, old_root), _h5_items(new, new_root)
                for key in sorted(set(a) | set(b)):
                    if key not in a or key not in b:
                        diffs.append(f"{rel}:{key}: only in {'this tree' if key in b else 'the other'}")
                    elif not _same(a[key][1], b[key][1]):
                        diffs.append(f"{rel}:{key}: differs")
            elif name.endswith(".npy"):
                if not _same(np.load(old), np.load(new)):
                    diffs.append(f"{rel}: differs")
            elif name.endswith((".off", ".obj", ".ply")):
                with open(old, "rb") as fa, open(new, "rb") as fb:
                    if fa.read() != fb.read():
                        diffs.append(f"{rel}: differs")
            else:
                compared -= 1
    return compared, diffs


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--against", required=True, help="the commit to compare this working tree with")
    parser.add_argument("--full", action="store_true", help="run the configs as shipped, not shrunk")
    parser.add_argument("--keep", help="keep the outputs in this folder")
    parser.add_argument("--compare", action="store_true", help="only compare the outputs kept in --keep")
    args = parser.parse_args(argv)
    log = lambda text: print(text, file=sys.stderr, flush=True)
    work = args.keep or tempfile.mkdtemp(prefix="sake-bits-")
    if not args.compare:
        old_tree = os.path.join(work, "tree")
        unpack(args.against, old_tree)
        log(f"{args.against}:")
        run_tree(old_tree, os.path.join(work, "old"), args.full, log)
        log("this tree:")
        run_tree(REPO, os.path.join(work, "new"), args.full, log)
    compared, diffs = compare(os.path.join(work, "old"), os.path.join(work, "new"))
    for line in diffs:
        print(line)
    print(
        f"{compared} files compared against {args.against}: {'the same bits' if not diffs else f'{len(diffs)} differences'}"
    )
    if not args.keep:
        shutil.rmtree(work, ignore_errors=True)
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main())
