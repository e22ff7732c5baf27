"""PNG figures of a bench report (matplotlib, Agg backend)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from terrainforge.bench.evaluate import METHODS  # noqa: E402

COLORS = {"ours": "#2b7bba", "baseline": "#e07b39", "baseline_sup": "#b0b0b0"}
LABELS = {"ours": "ours (3D boxes)", "baseline": "height field", "baseline_sup": "height field on our supports"}
PANELS = (("h_err_mean", "support height error, mean (cm)", 100), ("h_err_p95", "support height error, P95 (cm)", 100),
          ("fp_iou", "footprint IoU", 1), ("f2", "F1 at 2 cm", 1), ("f5", "F1 at 5 cm", 1),
          ("iou3d", "3D IoU (voxels)", 1), ("free_space", "free space under supports kept", 1),
          ("pen_rate", "frames penetrating > 1 cm (%)", 100), ("pen_max", "max penetration (cm)", 100))


def plot_metrics(report: dict, path: Path) -> None:
    families = list(report["summary"])
    fig, axes = plt.subplots(3, 3, figsize=(15, 11))
    width = 0.8 / len(METHODS)
    x = np.arange(len(families))
    for ax, (key, title, scale) in zip(axes.ravel(), PANELS):
        for k, method in enumerate(METHODS):
            values = [report["summary"][f][method].get(key) for f in families]
            values = np.array([np.nan if v is None else v * scale for v in values], float)
            bars = ax.bar(x + (k - (len(METHODS) - 1) / 2) * width, np.nan_to_num(values), width,
                          color=COLORS[method], label=LABELS[method])
            for bar, v in zip(bars, values):
                if not np.isfinite(v):
                    ax.text(bar.get_x() + bar.get_width() / 2, 0, "n/a", ha="center", va="bottom", fontsize=7)
        ax.set_title(title, fontsize=10)
        ax.set_xticks(x, families, rotation=25, ha="right", fontsize=8)
        ax.grid(axis="y", alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"terrainforge bench (seed {report['config']['seed']}, "
                 f"{report['instances_per_family']} per family): ours vs 2.5D height field", fontsize=12)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_flat(report: dict, path: Path) -> None:
    clips = report["flat"]["clips"]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    x = np.arange(len(clips))
    width = 0.8 / len(METHODS)
    for ax, key, title in ((axes[0], "raised_area", "false raised support area (m²)"),
                           (axes[1], "raised_components", "false raised components")):
        for k, method in enumerate(METHODS):
            ax.bar(x + (k - (len(METHODS) - 1) / 2) * width, [c["methods"][method][key] for c in clips],
                   width, color=COLORS[method], label=LABELS[method])
        ax.set_xticks(x, [c["clip"].split("/")[-1].rsplit(".", 1)[0] for c in clips], rotation=30,
                      ha="right", fontsize=8)
        ax.set_title(title, fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("real clips on flat ground: every raised support is false", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_worst_cases(result: dict, rasters, path: Path, why: str) -> None:
    """Top view: the truth's and each method's support heights, the true raised outline on every
    panel, and the ground-truth contact points."""
    grid = rasters.grid
    names = ["truth", *METHODS]
    vmax = max(float(np.max(rasters.heights[n])) for n in names)
    vmin = rasters.floor_z
    true_raised = rasters.heights["truth"] > rasters.floor_z + 0.05
    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 4.6), sharex=True, sharey=True)
    cmap = plt.get_cmap("viridis").with_extremes(under="white")
    xs = grid.origin[0] + (np.arange(grid.nx) + 0.5) * grid.cell
    ys = grid.origin[1] + (np.arange(grid.ny) + 0.5) * grid.cell
    for ax, name in zip(axes, names):
        h = rasters.heights[name]
        image = ax.imshow(np.where(h > rasters.floor_z + 0.005, h, vmin - 1).T, origin="lower",
                          extent=grid.extent, cmap=cmap, vmin=vmin + 1e-3, vmax=vmax, interpolation="nearest")
        ax.contour(xs, ys, true_raised.T.astype(float), levels=[0.5], colors="red", linewidths=0.8)
        if len(rasters.points):
            ax.plot(rasters.points[:, 0], rasters.points[:, 1], ".", ms=1.5, color="black")
        title = LABELS.get(name, name)
        if name in result.get("methods", {}):
            m = result["methods"][name]
            title += f"\nF1@5 {m['f5']:.2f}  IoU {m['fp_iou']:.2f}  pen {m['pen_max'] * 100:.1f} cm"
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("x (m)")
        ax.set_aspect("equal")
    axes[0].set_ylabel("y (m)")
    fig.colorbar(image, ax=axes, shrink=0.8, label="support height (m)")
    fig.suptitle(f"{result['family']} #{result['index']} (seed {result['seed']}): {why}; red = true raised "
                 "outline, dots = true contact points", fontsize=10)
    fig.savefig(path, dpi=90, bbox_inches="tight")
    plt.close(fig)


def plot_real_clip(clip, annotation, rep, path: Path) -> None:
    """One real clip: top views of the true supports and of our boxes (coloured by top height,
    the truth's outlines drawn over ours), and each sole's height over time against both."""
    from matplotlib.patches import Polygon as Patch
    from terrainforge.bench.real import _footprint, our_boxes
    from terrainforge.stages.evidence import foot_geoms, sole_height
    from terrainforge.links import FEET, in_group
    supports = clip.truth.get("supports", [])
    truth = [(_footprint(s["center"], s["half_size"], s["quat"]), s["top"]) for s in supports]
    ours = [(b["footprint"], b["top"]) for b in our_boxes(annotation.primitives) if b["level"]]
    tops = [t for _, t in truth + ours] or [0.0, 1.0]
    norm = matplotlib.colors.Normalize(min(min(tops), annotation.floor_z), max(tops) + 1e-6)
    cmap = plt.get_cmap("viridis")
    fig = plt.figure(figsize=(14, 9))
    grid = fig.add_gridspec(2, 2, height_ratios=(3, 2))
    views = (fig.add_subplot(grid[0, 0]), fig.add_subplot(grid[0, 1]))
    for ax, title, shapes in zip(views, ("truth (supports.json)", f"ours (floor {annotation.floor_z:.3f} m)"),
                                 (truth, ours)):
        for fp, top in shapes:
            ax.add_patch(Patch(np.asarray(fp.exterior.coords), closed=True, facecolor=cmap(norm(top)),
                               edgecolor="k", lw=0.5, alpha=0.8))
            c = fp.centroid
            ax.text(c.x, c.y, f"{top:.2f}", ha="center", va="center", fontsize=7)
        ax.set_title(title)
        ax.set_aspect("equal")
    for fp, _ in truth:                       # the truth's outlines over ours
        views[1].add_patch(Patch(np.asarray(fp.exterior.coords), closed=True, fill=False, edgecolor="r",
                                 lw=0.8, ls="--"))
    path_xy = rep.root_pos[:, :2]
    for ax in views:
        ax.plot(path_xy[:, 0], path_xy[:, 1], color="0.5", lw=0.8)
        ax.autoscale_view()
    fig.colorbar(matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap), ax=list(views), label="top (m)")
    ax = fig.add_subplot(grid[1, :])
    t = np.arange(rep.num_frames) / rep.fps
    for name in (n for n in rep.link_names if in_group(n, FEET)):
        ax.plot(t, sole_height(rep, foot_geoms(rep, name)), label=f"{name} sole")
    for _, top in truth:
        ax.axhline(top, color="k", lw=0.5)
    for _, top in ours:
        ax.axhline(top, color="r", lw=0.8, ls="--")
    ax.axhline(annotation.floor_z, color="g", lw=1.2, label="our floor")
    ax.set_xlabel("s")
    ax.set_ylabel("height (m): black truth tops, red dashed ours")
    ax.legend(loc="upper left", fontsize=8)
    fig.suptitle(f"{clip.set_name}/{clip.name}: {clip.truth.get('what', '')}")
    fig.savefig(path, dpi=80)
    plt.close(fig)
