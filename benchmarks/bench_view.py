"""Size and readiness of `sake view` pages at 100,000 and 1,000,000 points, and of the faces view.

    python benchmarks/bench_view.py [-o benchmarks/results/view.md] [--loads 3] [--no-faces]
    python benchmarks/bench_view.py --screenshot docs/view_faces.png   # only the screenshot of docs/guide/view.md

Each page is opened from file:// in headless Chromium with networking off (tests/browser.py);
"ready" is the page's own ``window.sakeReady``: milliseconds from navigation to the second
animation frame after plotly drew the figure and the neighbourhoods were decoded (the median of
``--loads`` loads, each in a fresh browser).  The synthetic pages hold a flat 2-D or 3-D sample
with truth, distortion and K = 16 neighbourhoods (no images); the faces page is `sake view` of the
faces stand-in (data_scripts/make_faces.py, 698 images) embedded with configs/fig11_faces.yaml.
"""

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from tests import browser  # noqa: E402

#: the caps the page must meet (bytes)
CAPS = {"2-D, 100,000 points": 20e6, "faces (698 images)": 15e6}
K = 16


def synthetic_page(n, dim, path, max_points=None):
    """Write the page of a flat n-point sample; returns (seconds to write, drawn points)."""
    from scipy.spatial import cKDTree

    from sakecli.cli.view import view

    rng = np.random.default_rng(0)
    Z = rng.uniform(0, 1, (n, dim)) * np.array([10.0, 3.0, 1.0][:dim])
    _, nb = cKDTree(Z).query(Z, K + 1, workers=-1)
    t = time.perf_counter()
    fig = view(
        Z,
        distortion=np.abs(rng.normal(0, 0.03, n)),
        neighbors=nb,
        colors={f"truth[{j}]": Z[:, j] for j in range(dim)},
        title=f"{n:,} points in {dim}-D",
        max_points=max_points,
    )
    fig.save(path)
    return time.perf_counter() - t, fig._page_data["shown"]


def faces_page(tmp):
    """Render the faces stand-in, embed it with the shipped config, write its view; returns the page."""
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    faces = os.path.join(tmp, "faces")
    subprocess.run(
        [sys.executable, os.path.join(ROOT, "data_scripts", "make_faces.py"), "--out", faces],
        check=True,
        env=env,
        stdout=subprocess.DEVNULL,
    )
    cli = [sys.executable, "-m", "sakecli.cli.main"]
    subprocess.run(
        cli
        + [
            "run",
            os.path.join(ROOT, "configs", "fig11_faces.yaml"),
            "-q",
            "--set",
            f"output={tmp}/fig11_faces",
            "--set",
            f"data.images={faces}",
        ],
        check=True,
        env=env,
        stdout=subprocess.DEVNULL,
    )
    page = os.path.join(tmp, "fig11_faces", "view.html")
    subprocess.run(
        cli + ["view", os.path.join(tmp, "fig11_faces"), "-o", page], check=True, env=env, stdout=subprocess.DEVNULL
    )
    return page


def take_screenshot(page, out):
    """The faces page with a point hovered (its thumbnail in the panel) and its neighbourhood clicked."""
    import imageio.v3 as iio

    driver = browser.start(1280, 720)
    try:
        browser.open_page(driver, page, timeout=300)
        n = driver.execute_script("return window.sake.data.shown")
        pixels = browser.drawn_pixels(driver, n)
        row = int(np.argmin(np.linalg.norm(pixels - np.median(pixels, axis=0), axis=1)))  # a central point
        browser.hover_and_click(driver, row, pixels[row])
        iio.imwrite(out, browser.screenshot(driver))
    finally:
        driver.quit()


def readiness(path, loads):
    """Median ready time (ms) over loads, each in a fresh browser, and the console errors seen."""
    times, errors = [], []
    for _ in range(loads):
        driver = browser.start()
        try:
            times.append(browser.open_page(driver, path, timeout=300))
            errors += browser.console_errors(driver) + browser.remote_requests(driver)
        finally:
            driver.quit()
    return statistics.median(times), min(times), max(times), errors


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("-o", "--output", default=os.path.join(ROOT, "benchmarks", "results", "view.md"))
    ap.add_argument("--loads", type=int, default=3)
    ap.add_argument("--no-faces", action="store_true")
    ap.add_argument("--screenshot", metavar="PNG", help="only write a screenshot of the faces view")
    args = ap.parse_args(argv)
    if browser.missing():
        sys.exit(f"bench_view needs a browser: {browser.missing()}")
    if args.screenshot:
        with tempfile.TemporaryDirectory() as tmp:
            take_screenshot(faces_page(tmp), args.screenshot)
        return
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        cases = [
            ("2-D, 1,000 points (plotly.js alone)", 1_000, 2, None),
            ("2-D, 100,000 points", 100_000, 2, None),
            ("3-D, 100,000 points", 100_000, 3, None),
            ("2-D, 1,000,000 points", 1_000_000, 2, None),
            ("3-D, 1,000,000 points", 1_000_000, 3, None),
            ("2-D, 1,000,000 points, all drawn", 1_000_000, 2, 1_000_000),
        ]
        for name, n, dim, cap in cases:
            path = os.path.join(tmp, "page.html")
            seconds, shown = synthetic_page(n, dim, path, cap)
            med, lo, hi, errors = readiness(path, args.loads)
            rows.append((name, shown, os.path.getsize(path), seconds, med, lo, hi, errors))
            print(rows[-1][:7], flush=True)
        if not args.no_faces:
            path = faces_page(tmp)
            med, lo, hi, errors = readiness(path, args.loads)
            rows.append(("faces (698 images)", 698, os.path.getsize(path), float("nan"), med, lo, hi, errors))
            print(rows[-1][:7], flush=True)
    load = os.getloadavg()
    lines = [
        "# `sake view`: page size and readiness",
        "",
        f"`make bench-view` (`benchmarks/bench_view.py`, {args.loads} loads each in a fresh headless Chromium, "
        f"software WebGL, networking off); ready = the page's `window.sakeReady` (ms from navigation to the "
        f"second frame after the figure is drawn; the neighbourhoods are decoded after that). {os.cpu_count()} "
        f"cores, load average at the end {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} (1 / 5 / 15 min).",
        "",
        "| page | points drawn | HTML (MB) | cap (MB) | write (s) | ready median (ms) | min-max (ms) | "
        "console errors |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, shown, size, seconds, med, lo, hi, errors in rows:
        cap = CAPS.get(name)
        lines.append(
            f"| {name} | {shown:,} | {size / 1e6:.1f} | {cap / 1e6:.0f} | "
            if cap
            else f"| {name} | {shown:,} | {size / 1e6:.1f} | | "
        )
        lines[-1] += (
            f"{'' if seconds != seconds else f'{seconds:.1f}'} | {med:.0f} | {lo:.0f}-{hi:.0f} | {len(errors)} |"
        )
    text = "\n".join(lines) + "\n"
    os.makedirs(os.path.dirname(os.path.abspath(args.output)), exist_ok=True)
    with open(args.output, "w") as fh:
        fh.write(text)
    print(text)


if __name__ == "__main__":
    main()
