"""Figures of the Oracle: one frame through the whole path, the threshold sweep and the ray errors."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import numpy as np

from racing.figures import pyplot, save_figure
from racing.perception.oracle.ipm import birds_eye
from racing.perception.plots import CLASS_COLOURS


def _ray_lines(ax, angles_deg, ranges_m, **style) -> None:
    """Rays from the car at the origin of a bird's-eye axis (x: left positive, y: forward)."""
    for k, (a, r) in enumerate(zip(angles_deg, ranges_m)):
        t = math.radians(a)
        ax.plot([0.0, r * math.sin(t)], [0.0, r * math.cos(t)], **(style if k == 0 else
                                                                 {**style, "label": None}))


def plot_oracle_sample(frame: np.ndarray, truth: np.ndarray, maps: dict[str, np.ndarray], used: str,
                       angles_deg: Sequence[float], oracle_m: np.ndarray, measured: np.ndarray, true_m: np.ndarray,
                       camera, path: str | Path, title: str = "", view_m: float = 40.0) -> None:
    """(a) frame, (b) true surface classes, (c–e) drivability maps (``maps``: label → (H, W)),
    (f) the ``used`` map from above, the rays measured on it (open ones dotted: the map cannot
    measure them) and the true rays."""
    from matplotlib.colors import ListedColormap

    plt = pyplot()
    fig, axes = plt.subplots(2, 3, figsize=(14.0, 9.2), constrained_layout=True)
    ax = axes.flat
    ax[0].imshow(frame, cmap="gray", vmin=0, vmax=255)
    ax[0].set_title("(a) camera frame (64×64)")
    ax[1].imshow(truth, cmap=ListedColormap(CLASS_COLOURS[:6]), vmin=-0.5, vmax=5.5, interpolation="nearest")
    ax[1].set_title("(b) true surface classes")
    for k, (label, m) in enumerate(maps.items()):
        image = ax[2 + k].imshow(m, cmap="RdYlGn", vmin=0, vmax=1, interpolation="nearest")
        ax[2 + k].set_title(f"({'cde'[k]}) {label.replace(', smoothed', chr(10) + 'smoothed')}")
    for a in ax[:5]:
        a.set_xticks([])
        a.set_yticks([])
    fig.colorbar(image, ax=axes[1, 1], fraction=0.046, pad=0.03, label="drivability score")
    top, extent = birds_eye(maps[used], camera, ahead_m=view_m, side_m=view_m / 2)
    bev = ax[5]
    bev.imshow(top, cmap="RdYlGn", vmin=0, vmax=1, extent=extent, interpolation="nearest")
    bev.set_facecolor("#d9d9d9")
    clipped = lambda r: np.minimum(r, 2 * view_m)  # noqa: E731
    shown = np.asarray(angles_deg)[measured]
    _ray_lines(bev, shown, clipped(oracle_m[measured]), color="tab:blue", linewidth=3.0, alpha=0.8,
               label="rays measured on the map")
    _ray_lines(bev, angles_deg, clipped(true_m), color="black", linewidth=1.0, linestyle="--", label="true rays")
    ends = np.radians(shown)
    bev.plot(clipped(oracle_m[measured]) * np.sin(ends), clipped(oracle_m[measured]) * np.cos(ends), "o",
             color="tab:blue", markersize=4)
    bev.plot(0, 0, marker="^", color="black", markersize=10)
    bev.set_xlim(view_m / 2, -view_m / 2)
    bev.set_ylim(-2, view_m)
    bev.set_xlabel("left [m]")
    bev.set_ylabel("ahead [m]")
    bev.set_title(f"(f) {used}\nfrom above (grey: not in view)")
    bev.legend(loc="upper left", fontsize=8, framealpha=0.9)
    if title:
        fig.suptitle(title)
    save_figure(fig, path)


def plot_oracle_report(report: dict, path: str | Path) -> None:
    """Left: drivable-area IoU against the threshold mode's t and the weighted mode's cut. Right:
    mean |ray error| per angle of the oracle (each source scored) beside SonarNet's on the same
    frames, and the out-of-view sources where the map leaves rays open."""
    plt = pyplot()
    fig, (left, right) = plt.subplots(1, 2, figsize=(13.5, 4.6))
    for label, scored in report["sources"].items():
        sweep = scored["sweep"]
        if sweep["threshold"]:
            left.plot(sweep["t"], sweep["threshold"], "o-", markersize=3, label=f"{label}: threshold mode, IoU vs t")
            left.plot(sweep["t"], sweep["weighted_cut"], "s-", markersize=3, label=f"{label}: weighted mode, IoU vs cut")
    left.axhline(0.9, color="gray", linestyle=":", label="goal 0.9")
    left.set_xlabel("t (threshold mode) / drivable cut (weighted mode)")
    left.set_ylabel("drivable-area IoU")
    left.set_ylim(0.5, 1.0)
    sigma = report["config"]["smoothing_sigma_px"]
    smoothing = f", smoothed σ={sigma:g} px" if sigma else ""
    left.set_title(f"threshold sweep ({report['split']} split{smoothing})"
                   if any(s["sweep"]["threshold"] for s in report["sources"].values())
                   else "threshold sweep: needs a segmenter (the true one-hot is 1 at every t)")
    left.legend(fontsize=7)
    angles = np.array([r["angle_deg"] for r in next(iter(report["sources"].values()))["rays"]])
    n = len(report["sources"]) + 1 + (len(report["out_of_view"]["sources"]) if report.get("out_of_view") else 0)
    width = 9.0 / n
    k = 0
    first = next(iter(report["sources"].values()))
    if report["sonarnet"] is not None:
        sn = [r.get("sonarnet_mae_measured_m") or r.get("sonarnet_mae_m") for r in first["rays"]]
        right.bar(angles + (k - n / 2 + 0.5) * width, sn, width, color="tab:gray",
                  label=f"SonarNet ({report['split']} frames; in view: those the oracle measures)")
    for label, scored in report["sources"].items():
        k += 1
        mae = [r["oracle_mae_m"] if r["in_view"] else np.nan for r in scored["rays"]]
        right.bar(angles + (k - n / 2 + 0.5) * width, mae, width, label=f"oracle in view: {label} map")
    if report.get("out_of_view"):
        for source in report["out_of_view"]["sources"]:
            k += 1
            mae = [r[f"{source}_mae_m"] if r[f"{source}_mae_m"] is not None and r["open_share"] > 0.5 else np.nan
                   for r in report["out_of_view"]["rays"]]
            right.bar(angles + (k - n / 2 + 0.5) * width, mae, width,
                      label=f"out of view: {source} (driven, {report['out_of_view']['segmentation']} map)")
    right.set_yscale("log")
    low, high = right.get_ylim()
    right.set_ylim(low, high * 30)  # room for the legend above the bars
    right.set_xlabel("ray angle [deg] (left positive)")
    right.set_ylabel("mean |error| [m]")
    right.set_xticks(angles[::2])
    right.set_title("ray error per angle")
    right.legend(fontsize=7, ncol=2, loc="upper center")
    fig.tight_layout()
    save_figure(fig, path)
