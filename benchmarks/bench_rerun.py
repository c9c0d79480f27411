"""How long a rerun of a finished run takes, against `sake --help` (the floor: starting the command).

Writes a clean Swiss roll of N points to a .npy, runs `sake run` on it once,
then times `sake run` again (every stage fresh) and `sake --help`, each
REPEAT times in fresh processes, and prints the medians.

    python benchmarks/bench_rerun.py [N] [REPEAT]
"""

import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np


def seconds(cmd, cwd):
    start = time.perf_counter()
    subprocess.run(cmd, cwd=cwd, check=True, capture_output=True)
    return time.perf_counter() - start


def main(n=200_000, repeat=3):
    from sakecli.data.generators import swiss_roll

    with tempfile.TemporaryDirectory() as folder:
        X, _ = swiss_roll(n, seed=0)
        np.save(os.path.join(folder, "X.npy"), X)
        with open(os.path.join(folder, "c.yaml"), "w") as fh:
            fh.write("data: {path: X.npy}\noutput: run\n")
        sake = [sys.executable, "-m", "sakecli.cli.main"]
        first = seconds(sake + ["run", "c.yaml", "-q"], folder)
        rerun = [seconds(sake + ["run", "c.yaml", "-q"], folder) for _ in range(repeat)]
        help_ = [seconds(sake + ["--help"], folder) for _ in range(repeat)]
        try:
            verify = f"{seconds(sake + ['run', 'c.yaml', '-q', '--verify'], folder):.2f} s"
        except subprocess.CalledProcessError:  # a version without --verify
            verify = "n/a"
    print(
        f"n = {n}: first run {first:.1f} s; rerun (all fresh) median {statistics.median(rerun):.2f} s "
        f"({', '.join(f'{s:.2f}' for s in rerun)}); sake --help median {statistics.median(help_):.2f} s; "
        f"difference {statistics.median(rerun) - statistics.median(help_):.2f} s; rerun --verify {verify}"
    )


if __name__ == "__main__":
    main(*(int(a) for a in sys.argv[1:]))
