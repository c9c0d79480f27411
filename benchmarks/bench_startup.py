"""Start-up time of the command line, as a ratio to `python -c "import numpy"` measured in the same run.

    python benchmarks/bench_startup.py [-o benchmarks/results/startup.md] [--repeats 15]

Each command runs in a fresh interpreter, the cases interleaved, ``--repeats`` times; the table
gives the median wall time of each and its ratio to the median of ``import numpy``.  The cases run
the console script's own code (``from sakecli.cli.main import main; main()``).
"""

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time

SCRIPT = "import sys; from sakecli.cli.main import main; sys.argv = ['sake'] + sys.argv[1:]; main()"
BAD_CONFIG = "output: out\ndata: {generator: swiss_roll, n: 100}\ngraph: {kk: 3}\n"
#: the targets (ratio to import numpy)
TARGETS = {"sake --help": 1.5, "sake run BAD.yaml (refused)": 2.0}


def timed(cmd, cwd):
    t = time.perf_counter()
    subprocess.run(cmd, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=False)
    return time.perf_counter() - t


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("-o", "--output", default=os.path.join("benchmarks", "results", "startup.md"))
    ap.add_argument("--repeats", type=int, default=15)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        with open(os.path.join(tmp, "bad.yaml"), "w") as fh:
            fh.write(BAD_CONFIG)
        cases = {
            "python -c 'import numpy'": [sys.executable, "-c", "import numpy"],
            "python -c 'pass'": [sys.executable, "-c", "pass"],
            "sake --help": [sys.executable, "-c", SCRIPT, "--help"],
            "sake run BAD.yaml (refused)": [sys.executable, "-c", SCRIPT, "run", "bad.yaml"],
            "sake inspect (an artifact)": None,
        }
        import numpy as np

        from sakecli.io.hdf5 import write_artifact

        write_artifact(
            os.path.join(tmp, "neighborhoods.h5"),
            "neighborhoods",
            {"index": np.zeros((3, 2), np.int64), "distance": np.zeros((3, 2))},
            {"K": 1},
        )
        cases["sake inspect (an artifact)"] = [sys.executable, "-c", SCRIPT, "inspect", "neighborhoods.h5"]
        times = {name: [] for name in cases}
        for cmd in cases.values():  # warm the file cache once
            timed(cmd, tmp)
        for _ in range(args.repeats):
            for name, cmd in cases.items():
                times[name].append(timed(cmd, tmp))
    base = statistics.median(times["python -c 'import numpy'"])
    lines = [
        "# Start-up of the command line",
        "",
        f"`python benchmarks/bench_startup.py`: median of {args.repeats} runs each, interleaved, each in a fresh "
        f"interpreter ({sys.version.split()[0]}); ratio to `python -c 'import numpy'` in the same run.",
        "",
        "| command | median (ms) | min (ms) | ratio to import numpy | target |",
        "|---|---|---|---|---|",
    ]
    for name, ts in times.items():
        med = statistics.median(ts)
        target = TARGETS.get(name)
        lines.append(
            f"| `{name}` | {1000 * med:.0f} | {1000 * min(ts):.0f} | {med / base:.2f} | "
            f"{f'<= {target}' if target else ''} |"
        )
    text = "\n".join(lines) + "\n"
    os.makedirs(os.path.dirname(os.path.abspath(args.output)), exist_ok=True)
    with open(args.output, "w") as fh:
        fh.write(text)
    print(text)


if __name__ == "__main__":
    main()
