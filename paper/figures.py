"""Rebuild the paper's figures: every config in configs/ through `sake run` / `sake deform`, the peers beside SAKE.

    python -m paper.figures [--out figures] [--runs runs/figures] [--only fig02,fig04] [--smoke]

Writes ``figures/figNN_<name>.png`` (Figs. 1 top, 2-15) and ``figures/summary.md``:
affine_error, rigid_error and seconds per method per figure, Fig. 4's
distance errors (Dijkstra vs corrected, total and binned by the number of
path edges) and the deformations' handle residuals.  ``--smoke`` runs a few
figures on small inputs (well under a minute) so the figure code is tested.

SAKE's seconds are the wall time of ``sake run --force`` (data loading and
artifact writing included); a peer's are those of its ``fit_transform``.  On
image data the peers get the images' exact PCA coordinates (all n - 1
components: the same pairwise distances, so the same neighbours, weights
and embeddings as on the raw pixels, at a fraction of the memory).
"""

import argparse
import contextlib
import io
import os
import subprocess
import sys
import time

import numpy as np

from sakecli.cli import plot
from sakecli.core.deform.mesh import mesh_edges
from sakecli.core.quality import affine_error, rigid_error
from sakecli.errors import SakeError
from sakecli.io.loaders import load_data
from sakecli.run.config import load_config

from .compare import PEERS, run_peer

#: the repository this driver belongs to: configs, data and data scripts are found here from any working folder
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def repo(relative):
    """A path inside the repository (``configs/...``, ``data/...``), whatever the working folder."""
    return os.path.join(REPO, relative)


#: the order figures are built in (Figs. 9 and 1 reuse the runs of Figs. 7, 8 and 12)
ORDER = (
    "fig02",
    "fig03",
    "fig04",
    "fig05",
    "fig06",
    "fig07",
    "fig08",
    "fig09",
    "fig10",
    "fig11",
    "fig12",
    "fig01",
    "fig13",
    "fig14",
    "fig15",
)

#: embedding figures: config, panels of peers (name, k) as the paper shows them, extra SAKE variants
EMBEDDINGS = {
    "fig02": dict(
        name="flat_patch",
        config=repo("configs/fig02_flat_patch.yaml"),
        peers=[("SpectralEmbedding", 12)],
        caption="Affine precision: a uniformly sampled flat patch in R^3",
    ),
    "fig03": dict(
        name="s_shape_hole",
        config=repo("configs/fig03_s_shape_hole.yaml"),
        peers=[("Isomap", 12), ("SpectralEmbedding", 12), ("HLLE", 12)],
        caption="Non-simply connected manifold: S-shape with a hole",
    ),
    "fig05": dict(
        name="swiss_roll_irregular",
        config=repo("configs/fig05_swiss_roll_irregular.yaml"),
        variants=[("SAKE, no correction", ["local.correction=false"])],
        caption="Geodesic curvature correction on a coarse, irregular Swiss roll",
    ),
    "fig06": dict(
        name="two_bumps",
        config=repo("configs/fig06_two_bumps.yaml"),
        peers=[("LLE", 24), ("HLLE", 24), ("LTSA", 24), ("MLLE", 24)],
        caption="Two bumps on a regular grid",
    ),
    "fig07": dict(
        name="swiss_roll_sparse_noise",
        config=repo("configs/fig07_swiss_roll_sparse_noise.yaml"),
        peers=[("LLE", 15), ("HLLE", 15), ("LTSA", 15), ("MLLE", 15)],
        caption="Swiss roll with sparse normal noise",
    ),
    "fig08": dict(
        name="swiss_roll_gaussian_noise",
        config=repo("configs/fig08_swiss_roll_gaussian_noise.yaml"),
        peers=[("LLE", 15), ("HLLE", 15), ("LTSA", 15), ("MLLE", 15)],
        caption="Swiss roll with Gaussian normal noise (sigma 0.28)",
    ),
    "fig10": dict(
        name="s_shape_variable_density",
        config=repo("configs/fig10_s_shape_variable_density.yaml"),
        peers=[(p, k) for k in (10, 20) for p in PEERS],
        caption="S-shape with 8x density variation and Gaussian noise",
    ),
    "fig11": dict(
        name="faces",
        config=repo("configs/fig11_faces.yaml"),
        images=repo("data/faces"),
        peers=[(p, 8) for p in PEERS],
        thumbnails=20,
        caption="Faces: 698 images 64 x 64 of a rendered head (truth: camera pan, tilt)",
    ),
    "fig12": dict(
        name="lightstage",
        config=repo("configs/fig12_lightstage.yaml"),
        images=repo("data/lightstage"),
        peers=[(p, 8) for p in PEERS],
        color=("lights.npy", 0),
        caption="Light stage: 221 RGB images 608 x 456 (truth: light azimuth, elevation; colour: the "
        "light direction's x, which does not wrap)",
    ),
}

DEFORMS = {
    "fig13": dict(
        name="bending_bars",
        caption="Bending bars: 120-degree bend (with and without inside poles) and a 90-degree twist",
        runs=[
            ("bend, 20 poles, 20 refinements", repo("configs/fig13_bar_bend.yaml"), []),
            ("bend, no poles", repo("configs/fig13_bar_bend.yaml"), ["poles=0", "refine=0"]),
            ("twist", repo("configs/fig13_bar_twist.yaml"), []),
        ],
        up="z",
        stripes=True,
    ),
    "fig14": dict(
        name="zoo",
        caption="Zoo: bunny, armadillo, camel",
        runs=[
            ("bunny", repo("configs/fig14_bunny.yaml"), []),
            ("armadillo", repo("configs/fig14_armadillo.yaml"), []),
            ("camel", repo("configs/fig14_camel.yaml"), []),
        ],
        up="y",
    ),
}

#: smaller inputs for --smoke (per figure: --set overrides of the SAKE run)
SMOKE = {
    "fig02": ["data.n=300"],
    "fig04": ["data.params.n_rings=6"],
    "fig15": ["data.n=250"],
}
SMOKE_FIGURES = ("fig02", "fig04", "fig13", "fig15")


# --------------------------------------------------------------------------- running the CLI
def sake(*args):
    """Run one `sake` command in this process; returns its stdout. A failing command raises SakeError."""
    from sakecli.cli.main import main

    buf = io.StringIO()
    try:
        with contextlib.redirect_stdout(buf):
            main(list(args), standalone_mode=False)
    except SystemExit as exc:
        if exc.code:
            raise SakeError(f"`sake {' '.join(args)}` failed (exit {exc.code}); run it by hand to see why") from None
    return buf.getvalue()


def sets(overrides):
    out = []
    for o in overrides:
        out += ["--set", o]
    return out


def run_embedding(config, output, overrides=()):
    """`sake run --force` on a config into ``output``; returns (embedding artifact, cfg, seconds)."""
    from sakecli.io.hdf5 import read_artifact

    overrides = [f"output={output}", *overrides]
    start = time.perf_counter()
    sake("run", config, "-q", "--force", *sets(overrides))
    seconds = time.perf_counter() - start
    cfg = load_config(config, overrides)
    return read_artifact(os.path.join(output, "embedding.h5"), "solve"), cfg, seconds


def exact_pca(X):
    """Coordinates of X in the span of its centred rows (isometric: all pairwise distances kept).

    Parameters
    ----------
    X : (n, D) array, D possibly huge

    Returns
    -------
    (n, r) float64, r <= n - 1
    """
    n, D = X.shape
    G = np.zeros((n, n))
    mean = X.mean(axis=0, dtype=np.float64)
    step = max(1, (1 << 24) // max(n, 1))
    for a in range(0, D, step):
        block = np.asarray(X[:, a : a + step], np.float64) - mean[a : a + step]
        G += block @ block.T
    w, V = np.linalg.eigh(G)
    keep = w > w.max() * 1e-12
    return V[:, keep][:, ::-1] * np.sqrt(w[keep][::-1])


def point_colors(spec, U, n):
    """Colour value per point: a column of a ground-truth file of the image folder, else U[:, 0]."""
    if "color" in spec:
        name, column = spec["color"]
        path = os.path.join(spec["images"], name)
        if os.path.isfile(path):
            values = np.load(path, allow_pickle=False)
            if values.shape[0] == n:
                return np.asarray(values, float)[:, column]
    return plot.color_values(U, n)


def align(Z, U):
    """Z rotated (or reflected) to best match U, for display only: orientation is arbitrary."""
    from sakecli.core.quality import rigid_fit

    if U is None or Z.shape[1] != U.shape[1]:
        return Z
    R, _ = rigid_fit(Z, U)
    return Z @ R


def scores(Z, U):
    if Z is None or U is None:
        return float("nan"), float("nan")
    return affine_error(Z, U), rigid_error(Z, U)


# --------------------------------------------------------------------------- embedding figures
class Driver:
    def __init__(self, out, runs, smoke=False, log=None):
        self.out = out
        self.runs = runs
        self.smoke = smoke
        self.rows = []  # (figure, method, affine, rigid, seconds)
        self.notes = {}  # figure -> list of markdown lines
        self.results = {}  # figure -> dict of what later figures reuse
        self.log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))

    def png(self, fig_id, name):
        return os.path.join(self.out, f"{fig_id}_{name}.png")

    def add_row(self, fig_id, method, Z, U, seconds):
        aff, rig = scores(Z, U)
        self.rows.append((fig_id, method, aff, rig, seconds, Z is None))
        status = "failed" if Z is None else f"affine {aff:.3e}  rigid {rig:.3e}"
        self.log(f"  {fig_id} {method:30s} {status}  {seconds:7.2f} s")
        return aff

    def overrides(self, fig_id):
        return SMOKE.get(fig_id, []) if self.smoke else []

    def embedding(self, fig_id):
        spec = EMBEDDINGS[fig_id]
        if "images" in spec:
            ensure_images(spec["images"])
        art, cfg, secs = run_embedding(spec["config"], os.path.join(self.runs, fig_id), self.overrides(fig_id))
        U = art.datasets.get("truth")
        Z = art["Z"]
        panels = [("SAKE", Z, secs)]
        self.add_row(fig_id, "SAKE", Z, U, secs)
        for label, extra in spec.get("variants", []):
            a2, _, s2 = run_embedding(
                spec["config"], os.path.join(self.runs, f"{fig_id}_variant"), self.overrides(fig_id) + extra
            )
            panels.append((label, a2["Z"], s2))
            self.add_row(fig_id, label, a2["Z"], U, s2)
        ds = load_data(cfg["data"])
        X = ds.X[art["input_rows"]]
        Xp = exact_pca(X) if "images" in spec else np.asarray(X, float)
        for peer, k in spec.get("peers", []):
            Zp, sp = run_peer(peer, Xp, cfg["dim"], k)
            label = f"{peer} (k={k})"
            panels.append((label, Zp, sp))
            self.add_row(fig_id, label, Zp, U, sp)
        self.results[fig_id] = dict(art=art, cfg=cfg, X=X, U=U, names=ds.names, seconds=secs)
        fig = self.panel_figure(spec, X, U, panels, ds.names)
        plot.save(fig, self.png(fig_id, spec["name"]))

    def panel_figure(self, spec, X, U, panels, names):
        plt = plot.pyplot()
        from matplotlib.gridspec import GridSpec

        c = point_colors(spec, U, X.shape[0])
        count = len(panels) + 1
        ncols = min(count, 4 if count <= 8 else 5)
        nrows = int(np.ceil(count / ncols))
        fig = plt.figure(figsize=(3.0 * ncols, 3.0 * nrows + 0.4))
        grid = GridSpec(nrows, ncols, figure=fig)
        if "images" in spec:
            ax = fig.add_subplot(grid[0])
            image_grid(ax, spec["images"], names, 9)
            ax.set_title(f"input: {X.shape[0]} images in R^{X.shape[1]}", fontsize=8)
        else:
            D = X.shape[1]
            ax = plot.add_axes(fig, grid, 0, D)
            plot.scatter_points(ax, X[:, :3], c, f"input in R^{D}")
            if D >= 3:
                ax.view_init(elev=20, azim=-70)
        for k, (label, Z, _secs) in enumerate(panels):
            d = 0 if Z is None else min(Z.shape[1], 3)
            ax = plot.add_axes(fig, grid, k + 1, d)
            if Z is None:
                ax.text(0.5, 0.5, "failed", ha="center", va="center", transform=ax.transAxes)
                ax.set_xticks([])
                ax.set_yticks([])
                ax.set_title(label, fontsize=8)
                continue
            aff, _ = scores(Z, U)
            Z = align(Z, U)
            plot.scatter_points(ax, Z, c, f"{label}\naffine_error {aff:.2e}")
            if spec.get("thumbnails") and label == "SAKE":
                picks = plot.spread_picks(Z, spec["thumbnails"])
                plot.thumbnails(ax, Z, image_loader(spec["images"], names, 48), picks, zoom=0.5)
        fig.suptitle(spec["caption"], fontsize=9)
        fig.tight_layout()
        return fig

    # ----------------------------------------------------------------------- special figures
    def fig01(self):
        """Fig. 1 (top): the light-stage SAKE embedding with a few images at their points."""
        r = self.results.get("fig12")
        if r is None:
            self.embedding("fig12")
            r = self.results["fig12"]
        Z, U, names = r["art"]["Z"], r["U"], r["names"]
        Z = align(Z, U)
        plt = plot.pyplot()
        fig = plt.figure(figsize=(9.0, 6.0))
        ax = fig.add_subplot(111)
        plot.scatter_points(ax, Z, point_colors(EMBEDDINGS["fig12"], U, Z.shape[0]), s=10)
        picks = plot.spread_picks(Z, 10)
        plot.thumbnails(ax, Z, image_loader(EMBEDDINGS["fig12"]["images"], names, 96), picks, zoom=0.7)
        aff, _ = scores(Z, U)
        ax.set_title(
            f"SAKE 2-D embedding of the {Z.shape[0]} light-stage images (colour: the light "
            f"direction's x; red: the images shown), affine_error {aff:.2e}",
            fontsize=9,
        )
        fig.tight_layout()
        plot.save(fig, self.png("fig01", "lightstage_top"))
        self.add_row("fig01", "SAKE (run of Fig. 12)", Z, U, r["seconds"])

    def fig04(self):
        """Fig. 4: Dijkstra vs corrected pairwise distances on the spherical-cap mesh."""
        from sakecli.data.generators import spherical_cap_mesh

        n_rings = 6 if self.smoke else 12
        # the SAKE run of the config, for the summary (the cap is not developable: U keeps distances to the centre)
        art, cfg, secs = run_embedding(
            repo("configs/fig04_spherical_cap.yaml"), os.path.join(self.runs, "fig04"), self.overrides("fig04")
        )
        self.add_row("fig04", "SAKE", art["Z"], art.datasets.get("truth"), secs)
        params = cfg["data"]["params"]
        V, F, geodesic = spherical_cap_mesh(params.get("n_rings", n_rings), radius=params.get("radius", 1.0))
        start = time.perf_counter()
        res = cap_distance_errors(V, F, geodesic())
        res["seconds"] = time.perf_counter() - start
        self.results["fig04"] = res
        plt = plot.pyplot()
        fig = plt.figure(figsize=(11.0, 3.6))
        for k, (elev, title) in enumerate(((90, "top view"), (0, "side view"))):
            ax = fig.add_subplot(1, 3, k + 1, projection="3d")
            plot.render_geometry(ax, V, F, elev=elev, azim=-90, title=f"cap mesh ({V.shape[0]} vertices), {title}")
            from mpl_toolkits.mplot3d.art3d import Line3DCollection

            E = mesh_edges(F)
            ax.add_collection3d(Line3DCollection(V[E], colors="k", linewidths=0.2))
        ax = fig.add_subplot(1, 3, 3)
        h = res["bins"]
        ax.bar(h["edges"] - 0.2, 100 * h["dijkstra"], width=0.4, label=f"Dijkstra ({100 * res['dijkstra']:.2f}%)")
        ax.bar(h["edges"] + 0.2, 100 * h["corrected"], width=0.4, label=f"corrected ({100 * res['corrected']:.2f}%)")
        ax.set_xlabel("edges in the shortest path")
        ax.set_ylabel("relative L2 error of the distances (%)")
        ax.legend(fontsize=7)
        ax.set_title(
            f"total: Dijkstra / corrected = {res['ratio']:.2f}; ||(D - G) / G||: "
            f"{res['dijkstra_pairs']:.1f} -> {res['corrected_pairs']:.1f}",
            fontsize=8,
        )
        fig.suptitle(
            "Geodesic distance correction on a spherical cap (half-angle 60 deg), whole cap as one neighborhood",
            fontsize=9,
        )
        fig.tight_layout()
        plot.save(fig, self.png("fig04", "spherical_cap"))
        self.log(f"  fig04 Dijkstra {res['dijkstra']:.4f}  corrected {res['corrected']:.4f}  ratio {res['ratio']:.2f}")

    def fig09(self):
        """Fig. 9: per-point MDS residual and relative position error of the noisy rolls (runs of Figs. 8, 7)."""
        plt = plot.pyplot()
        fig = plt.figure(figsize=(8.0, 7.0))
        for row, fig_id in enumerate(("fig08", "fig07")):
            r = self.results.get(fig_id)
            if r is None:
                self.embedding(fig_id)
                r = self.results[fig_id]
            art = r["art"]
            Z = align(art["Z"], r["U"])
            for col, key in enumerate(("mds_residual", "relative_position_error")):
                ax = fig.add_subplot(2, 2, 2 * row + col + 1)
                v = np.asarray(art[key], float)
                ax.scatter(Z[:, 0], Z[:, 1], c=v, s=4, cmap="magma", linewidths=0)
                ax.set_aspect("equal", adjustable="datalim")
                ax.set_xticks([])
                ax.set_yticks([])
                sm = plt.cm.ScalarMappable(cmap="magma", norm=plt.Normalize(float(v.min()), float(v.max())))
                fig.colorbar(sm, ax=ax, shrink=0.8)
                ax.set_title(
                    f"{EMBEDDINGS[fig_id]['caption'].split(' with ')[1]}: {key}\nmean {v.mean():.2e}", fontsize=8
                )
            self.add_row("fig09", f"SAKE (run of Fig. {int(fig_id[3:])})", Z, r["U"], r["seconds"])
            self.notes.setdefault("fig09", []).append(
                f"- Fig. {int(fig_id[3:])} run: mean mds_residual {art.attrs['mean_mds_residual']:.3e}, mean "
                f"relative_position_error {art.attrs['mean_relative_position_error']:.3e}"
            )
        fig.suptitle("Embedding errors: Gaussian noise (top), sparse noise (bottom)", fontsize=9)
        fig.tight_layout()
        plot.save(fig, self.png("fig09", "embedding_errors"))

    def fig15(self):
        """Fig. 15: the planar S-shaped band reduced to 1, 2 and 3 dimensions."""
        import h5py
        import yaml

        base = repo("configs/fig15_s_curve_2d.yaml")
        cfg = load_config(base, [f"output={self.runs}/fig15_data", *self.overrides("fig15")])
        ds = load_data(cfg["data"])
        X2, U = np.asarray(ds.X, float), np.asarray(ds.U, float)
        # dim must stay below the data's dimension: the same points, isometrically in R^4 (zero padding)
        os.makedirs(self.runs, exist_ok=True)
        data_path = os.path.join(self.runs, "fig15_s_curve_r4.h5")
        with h5py.File(data_path, "w") as f:
            f["X"] = np.hstack([X2, np.zeros((X2.shape[0], 2))])
            f["U"] = U
        with open(base) as fh:
            raw = yaml.safe_load(fh)
        raw["data"] = {"path": os.path.basename(data_path)}  # beside the config: relative to its folder
        config = os.path.join(self.runs, "fig15_s_curve_r4.yaml")
        with open(config, "w") as fh:
            yaml.safe_dump(raw, fh)
        plt = plot.pyplot()
        fig = plt.figure(figsize=(12.0, 3.4))
        c = plot.color_values(U, X2.shape[0])
        ax = fig.add_subplot(1, 4, 1)
        plot.scatter_points(ax, X2, c, f"input: {X2.shape[0]} points in R^2")
        for k, dim in enumerate((1, 2, 3)):
            art, _, secs = run_embedding(config, os.path.join(self.runs, f"fig15_dim{dim}"), [f"dim={dim}"])
            Z = art["Z"]
            aff = self.add_row("fig15", f"SAKE dim={dim}", Z, U, secs)
            Z = Z if dim != 2 else align(Z, X2)
            if dim > 1:
                ref = affine_error(Z, X2), rigid_error(Z[:, :2], X2) if dim == 2 else float("nan")
                self.notes.setdefault("fig15", []).append(
                    f"- dim = {dim}: against the input points themselves, affine_error {ref[0]:.3e}"
                    + (f", rigid_error {ref[1]:.3e}" if dim == 2 else "")
                    + (
                        f"; spread of the extra coordinate / first coordinate {np.std(Z[:, 2]) / np.std(Z[:, 0]):.2e}"
                        if dim == 3
                        else ""
                    )
                )
            ax = fig.add_subplot(1, 4, k + 2, projection="3d" if dim == 3 else None)
            plot.scatter_points(ax, Z, c, f"SAKE, dim = {dim}\naffine_error {aff:.2e} (vs arc length)")
        fig.suptitle("Choice of dimensionality: a planar S-shaped band", fontsize=9)
        fig.tight_layout()
        plot.save(fig, self.png("fig15", "s_curve_2d"))

    def deform(self, fig_id):
        """Figs. 13, 14: deformations through `sake deform`, before/after with the handles marked."""
        from sakecli.io.hdf5 import read_artifact
        from sakecli.io.mesh import read_geometry
        from sakecli.run.deform_config import load_deform_config

        spec = DEFORMS[fig_id]
        runs = spec["runs"][2:] if self.smoke else spec["runs"]
        plt = plot.pyplot()
        fig = plt.figure(figsize=(max(2.4 * 2 * len(runs), 8.0), 3.2))
        for k, (label, config, extra) in enumerate(runs):
            output = os.path.join(self.runs, f"{fig_id}_{k}")
            overrides = [f"output={output}", *extra]
            start = time.perf_counter()
            sake("deform", config, "-q", *sets(overrides))
            secs = time.perf_counter() - start
            cfg = load_deform_config(config, overrides)
            art = read_artifact(os.path.join(output, "deform.h5"), "deform")
            V, F = read_geometry(cfg["input"])
            Z = art["positions"]
            H, group, T = art["handle_indices"], art["handle_group"], art["handle_targets"]
            colors = plot.handle_colors(group, plot.moved_groups(V, H, T, group))
            a = art.attrs
            both = np.vstack([plot.view_transform(V, spec["up"]), plot.view_transform(Z, spec["up"])])
            stripes = plot.stripe_colors(plot.view_transform(V, spec["up"]), F) if spec.get("stripes") else None
            for j, (P, title) in enumerate(((V, f"{label}: before"), (Z, "after"))):
                ax = fig.add_subplot(1, 2 * len(runs), 2 * k + j + 1, projection="3d")
                plot.render_geometry(
                    ax,
                    plot.view_transform(P, spec["up"]),
                    F,
                    H,
                    colors,
                    title=title,
                    limits=both,
                    elev=10,
                    azim=-70 if spec["up"] == "y" else -60,
                    face_colors=stripes,
                )
            row = (
                fig_id,
                label,
                a["max_handle_residual"],
                a.get("edge_length_rms", float("nan")),
                a.get("volume_change", float("nan")),
                secs,
            )
            self.notes.setdefault("deform", []).append(row)
            self.log(f"  {fig_id} {label:30s} handle residual {a['max_handle_residual']:.2e}  {secs:7.2f} s")
        fig.suptitle(spec["caption"] + " (red: moved handles, blue: pinned)", fontsize=9)
        fig.subplots_adjust(left=0.0, right=1.0, bottom=0.0, top=0.88, wspace=0.0)
        plot.save(fig, self.png(fig_id, spec["name"]))

    # ----------------------------------------------------------------------- driver
    def build(self, fig_id):
        if fig_id in EMBEDDINGS:
            return self.embedding(fig_id)
        if fig_id in DEFORMS:
            return self.deform(fig_id)
        return getattr(self, fig_id)()

    def summary(self, total_seconds):
        lines = [
            "# Figures: SAKE and the peers, measured",
            "",
            f"{'Smoke run (small inputs). ' if self.smoke else ''}Built by `python -m paper.figures` in "
            f"{total_seconds:.0f} s. affine_error / rigid_error against each figure's ground truth "
            f"(docs/design.md); SAKE seconds are `sake run --force` wall time, a peer's its fit_transform. "
            f"rigid_error allows no scale: the scikit-learn methods return unit-variance coordinates, so "
            f"theirs is near 1 whatever their shape. The light stage's truth azimuth wraps at 180 degrees "
            f"for lights behind the figure, which no 2-D map follows affinely.",
            "",
            "| figure | method | affine_error | rigid_error | seconds |",
            "|---|---|---|---|---|",
        ]
        for fig_id, method, aff, rig, secs, failed in self.rows:
            a, r = ("failed", "failed") if failed else (f"{aff:.3e}", f"{rig:.3e}")
            lines.append(f"| {fig_id} | {method} | {a} | {r} | {secs:.2f} |")
        res = self.results.get("fig04")
        if res:
            lines += [
                "",
                "## Fig. 4: geodesic distance correction on the spherical cap",
                "",
                f"Cap mesh: {res['n_vertices']} vertices, {res['n_pairs']} vertex pairs; graph = the mesh "
                f"edges; the whole cap is one neighborhood (PCA tangent plane of all vertices). Total "
                f"relative L2 error of all pairwise distances against the exact geodesics:",
                "",
                "| distances | relative L2 error |",
                "|---|---|",
                f"| Dijkstra | {res['dijkstra']:.4e} |",
                f"| corrected | {res['corrected']:.4e} |",
                f"| ratio Dijkstra / corrected | {res['ratio']:.2f} |",
                "",
                f"As the 2-norm of the per-pair relative errors ||(D - G) / G|| (not divided by the number "
                f"of pairs): Dijkstra {res['dijkstra_pairs']:.2f}, corrected {res['corrected_pairs']:.2f}, "
                f"ratio {res['dijkstra_pairs'] / res['corrected_pairs']:.2f}.",
                "",
                "Binned by the number of edges in the shortest path:",
                "",
                "| edges | pairs | Dijkstra | corrected | ratio |",
                "|---|---|---|---|---|",
            ]
            b = res["bins"]
            for e, cnt, dj, co in zip(b["edges"], b["pairs"], b["dijkstra"], b["corrected"]):
                lines.append(f"| {e} | {cnt} | {dj:.4e} | {co:.4e} | {dj / max(co, 1e-300):.2f} |")
            for K, r in sorted(res.get("local", {}).items()):
                lines.append("")
                lines.append(
                    f"SAKE's own neighborhoods (K = {K} geodesic nearest vertices of every vertex, all "
                    f"pairs inside each): Dijkstra {r[0]:.4e}, corrected {r[1]:.4e}, ratio "
                    f"{r[0] / r[1]:.2f}."
                )
        if "fig09" in self.notes:
            lines += ["", "## Fig. 9: SAKE's diagnostics on the noisy rolls", "", *self.notes["fig09"]]
        if "fig15" in self.notes:
            lines += ["", "## Fig. 15: the planar S reduced to 1, 2 and 3 dimensions", "", *self.notes["fig15"]]
        if "deform" in self.notes:
            lines += [
                "",
                "## Figs. 13, 14: deformations (`sake deform`)",
                "",
                "| figure | model | max handle residual | edge_length_rms | volume_change | seconds |",
                "|---|---|---|---|---|---|",
            ]
            for fig_id, label, res_h, rms, vol, secs in self.notes["deform"]:
                lines.append(f"| {fig_id} | {label} | {res_h:.2e} | {rms:.4f} | {vol:+.4f} | {secs:.2f} |")
        path = os.path.join(self.out, "summary.md")
        with open(path, "w") as fh:
            fh.write("\n".join(lines) + "\n")
        return path


# --------------------------------------------------------------------------- Fig. 4 numbers
def edge_graph(V, F):
    """Sparse symmetric CSR graph of the mesh edges weighted by their lengths."""
    import scipy.sparse as sp

    E = mesh_edges(F)
    w = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    n = V.shape[0]
    G = sp.coo_matrix((np.r_[w, w], (np.r_[E[:, 0], E[:, 1]], np.r_[E[:, 1], E[:, 0]])), shape=(n, n)).tocsr()
    G.sort_indices()
    return G


def path_edge_counts(pred):
    """Number of edges of each shortest path from scipy's predecessor matrix (n, n)."""
    n = pred.shape[0]
    rows = np.repeat(np.arange(n)[:, None], n, axis=1)
    hops = np.zeros((n, n), np.int64)
    p = np.where(pred < 0, rows, pred)
    for _ in range(n):
        new = np.where(pred < 0, 0, hops[rows, p] + 1)
        if np.array_equal(new, hops):
            break
        hops = new
    return hops


def cap_distance_errors(V, F, exact, local_K=(12, 24, 48)):
    """Relative L2 errors of Dijkstra and corrected distances against exact geodesics (paper Fig. 4).

    Parameters
    ----------
    V : (n, 3) mesh vertices, F : (f, 3) triangles
    exact : (n, n) exact geodesic distances
    local_K : neighborhood sizes for the per-vertex comparison (SAKE's neighborhoods)

    Returns
    -------
    dict: dijkstra, corrected, ratio (||D - G|| / ||G|| over all pairs i < j), dijkstra_pairs,
    corrected_pairs (||(D - G) / G||, the 2-norm of the per-pair relative errors), bins (per number of
    path edges), local {K: (dijkstra, corrected)}, n_vertices, n_pairs
    """
    from scipy.sparse.csgraph import shortest_path

    from sakecli.core.kernels.local import local_squared_distances
    from sakecli.core.local import gram_blocks

    G = edge_graph(V, F)
    n = V.shape[0]
    D, pred = shortest_path(G, directed=False, return_predecessors=True)
    hops = path_edge_counts(pred)
    members = np.arange(n, dtype=np.int64)[None, :]
    indptr, indices = G.indptr.astype(np.int64), G.indices.astype(np.int64)
    sq, _ = local_squared_distances(members, gram_blocks(V, members), indptr, indices, 2, True, False)
    C = np.sqrt(sq[0])
    iu = np.triu_indices(n, 1)
    ex, dj, co, hp = exact[iu], D[iu], C[iu], hops[iu]

    def rel(a, b):
        return float(np.linalg.norm(a - b) / np.linalg.norm(b))

    edges = np.unique(hp)
    bins = {
        "edges": edges,
        "pairs": np.array([np.sum(hp == e) for e in edges]),
        "dijkstra": np.array([rel(dj[hp == e], ex[hp == e]) for e in edges]),
        "corrected": np.array([rel(co[hp == e], ex[hp == e]) for e in edges]),
    }
    local = {}
    for K in local_K:
        if K + 1 > n:
            continue
        mem = np.argsort(D, axis=1, kind="stable")[:, : K + 1].astype(np.int64)
        sqK, _ = local_squared_distances(mem, gram_blocks(V, mem), indptr, indices, 2, True, False)
        a, b = np.triu_indices(K + 1, 1)
        ii, jj = mem[:, a].ravel(), mem[:, b].ravel()
        local[K] = (rel(D[ii, jj], exact[ii, jj]), rel(np.sqrt(sqK[:, a, b]).ravel(), exact[ii, jj]))
    d_tot, c_tot = rel(dj, ex), rel(co, ex)
    # the same totals as the 2-norm of the per-pair relative errors (not divided by the number of pairs)
    d_pairs, c_pairs = (float(np.linalg.norm((a - ex) / ex)) for a in (dj, co))
    return {
        "dijkstra": d_tot,
        "corrected": c_tot,
        "ratio": d_tot / c_tot,
        "bins": bins,
        "local": local,
        "dijkstra_pairs": d_pairs,
        "corrected_pairs": c_pairs,
        "n_vertices": n,
        "n_pairs": int(ex.size),
    }


# --------------------------------------------------------------------------- images
def ensure_images(folder):
    """Render an image stand-in with its data script when the folder is missing."""
    if os.path.isfile(os.path.join(folder, "truth.npy")):
        return
    script = {
        repo("data/faces"): repo("data_scripts/make_faces.py"),
        repo("data/lightstage"): repo("data_scripts/make_lightstage.py"),
    }
    if folder not in script:
        raise SakeError(f"image folder '{folder}' is missing")
    subprocess.run([sys.executable, script[folder], "--out", folder], check=True)


def image_loader(folder, names, size):
    """i -> thumbnail (about ``size`` pixels on its longer side) of image names[i] of a folder."""
    return lambda i: plot.thumbnail(os.path.join(folder, names[i]), size)


def image_grid(ax, folder, names, count):
    """A square grid of the first ``count`` images of a folder in one axes."""
    side = int(np.ceil(np.sqrt(count)))
    tiles = [plot.thumbnail(os.path.join(folder, names[i]), 64) for i in range(min(count, len(names)))]
    h, w = tiles[0].shape[:2]
    shape = (side * h, side * w) + tiles[0].shape[2:]
    canvas = np.ones(shape)
    for t, tile in enumerate(tiles):
        r, c = divmod(t, side)
        canvas[r * h : r * h + tile.shape[0], c * w : c * w + tile.shape[1]] = tile
    ax.imshow(canvas, cmap="gray" if canvas.ndim == 2 else None, vmin=0, vmax=1)
    ax.set_xticks([])
    ax.set_yticks([])


# --------------------------------------------------------------------------- entry point
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="figures", help="folder for the PNGs and summary.md (default figures)")
    ap.add_argument(
        "--runs",
        default=None,
        help="folder for the runs' artifacts (default runs/figures, runs/figures-smoke with --smoke)",
    )
    ap.add_argument("--only", default=None, help="comma-separated figures, e.g. fig02,fig04")
    ap.add_argument("--smoke", action="store_true", help="a few figures on small inputs (under a minute)")
    args = ap.parse_args(argv)
    runs = args.runs or os.path.join("runs", "figures-smoke" if args.smoke else "figures")
    todo = SMOKE_FIGURES if args.smoke else ORDER
    if args.only:
        wanted = [f.strip() for f in args.only.split(",") if f.strip()]
        unknown = [f for f in wanted if f not in ORDER]
        if unknown:
            ap.error(f"unknown figures {unknown}; choose from {', '.join(ORDER)}")
        todo = [f for f in ORDER if f in wanted]
    os.makedirs(args.out, exist_ok=True)
    driver = Driver(args.out, runs, smoke=args.smoke)
    start = time.perf_counter()
    for fig_id in todo:
        t = time.perf_counter()
        driver.log(f"{fig_id} ...")
        driver.build(fig_id)
        driver.log(f"{fig_id} done in {time.perf_counter() - t:.1f} s")
    path = driver.summary(time.perf_counter() - start)
    driver.log(f"wrote {path} ({time.perf_counter() - start:.0f} s in all)")
    return driver


if __name__ == "__main__":
    try:
        main()
    except SakeError as exc:
        print(f"Error: {exc}", file=sys.stderr)
        sys.exit(2)
