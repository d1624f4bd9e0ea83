"""Figures of the ray CNN: the loss weightings (paper Fig. 4), loss curves (Fig. 6), a sample
input/output pair (Fig. 3) and the per-ray error over the ray angles."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import numpy as np

from racing.figures import pyplot, save_figure
from racing.perception.common.weighting import heuristic_weights, sample_weights


def plot_weightings(angles_deg: Sequence[float], action_grad: np.ndarray, path: str | Path, floor: float = 0.1,
                    rng_seed: int = 0) -> None:
    """The three weightings over the ray angles; the gradient one with its spread over samples."""
    plt = pyplot()
    angles = np.asarray(angles_deg)
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6), sharey=True)
    axes[0].bar(angles, np.ones_like(angles), width=6.0, color="tab:gray")
    axes[0].set_title("(a) uniform")
    axes[1].bar(angles, heuristic_weights(angles), width=6.0, color="tab:blue")
    axes[1].set_title("(b) heuristic: 1 + 3 (θ/90°)², mean 1")
    weights = sample_weights("gradient", angles, action_grad, floor=floor)
    low, high = np.percentile(weights, [10, 90], axis=0)
    axes[2].fill_between(angles, low, high, color="tab:orange", alpha=0.25, label="10–90 % of samples")
    rng = np.random.default_rng(rng_seed)
    for row in rng.choice(len(weights), size=min(5, len(weights)), replace=False):
        axes[2].plot(angles, weights[row], color="tab:orange", alpha=0.35, linewidth=0.8)
    axes[2].plot(angles, weights.mean(axis=0), color="tab:red", linewidth=2, label="mean")
    axes[2].set_title(f"(c) gradient |∂steer/∂sonar|, {len(weights):,} samples")
    axes[2].legend(fontsize=8)
    for ax in axes:
        ax.set_xlabel("ray angle [deg] (left positive)")
        ax.set_xticks([-90, -45, 0, 45, 90])
    axes[0].set_ylabel("loss weight")
    fig.tight_layout()
    save_figure(fig, path)


def plot_loss_curves(history: Sequence[dict], path: str | Path, weighting: str) -> None:
    plt = pyplot()
    epochs = [h["epoch"] for h in history]
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3.6))
    left.plot(epochs, [h["train_loss"] for h in history], "o-", label="train")
    left.plot(epochs, [h["dev_loss"] for h in history], "s-", label="dev")
    left.set_yscale("log")
    left.set_title(f"{weighting}-weighted L2 loss")
    left.set_xlabel("epoch")
    left.legend()
    right.plot(epochs, [h["dev_mae_m"] for h in history], "s-", color="tab:green")
    right.set_title("dev mean absolute ray error")
    right.set_ylabel("m")
    right.set_xlabel("epoch")
    fig.tight_layout()
    save_figure(fig, path)


def _draw_rays(ax, angles_deg, readings, max_range_m, **style) -> None:
    for angle, reading in zip(angles_deg, readings):
        theta = math.radians(angle)
        r = reading * max_range_m
        ax.plot([0, -r * math.sin(theta)], [0, r * math.cos(theta)], **style)


def plot_sample(frames: np.ndarray, true_sonar: np.ndarray, predicted: np.ndarray, steer: float,
                angles_deg: Sequence[float], path: str | Path, max_range_m: float = 200.0, title: str = "") -> None:
    """Fig. 3: current frame, the stacked frames, true and predicted sonar as rays, the agent's steering."""
    plt = pyplot()
    fig = plt.figure(figsize=(12, 5.5))
    grid = fig.add_gridspec(2, 5)
    images = [(fig.add_subplot(grid[0, 1]), frames[-1], "current frame")]
    n = len(frames)
    images += [(fig.add_subplot(grid[1, k]), frames[k], f"stacked t{k - n + 1}" if k < n - 1 else "stacked t")
               for k in range(min(n, 3))]
    for ax, image, label in images:
        ax.imshow(image, cmap="gray", vmin=0, vmax=255)
        ax.set_title(label, fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    rays = fig.add_subplot(grid[:, 3:])
    _draw_rays(rays, angles_deg, true_sonar, max_range_m, color="tab:blue", linewidth=2, alpha=0.6)
    _draw_rays(rays, angles_deg, predicted, max_range_m, color="tab:red", linewidth=1, linestyle="--")
    rays.plot([], [], color="tab:blue", linewidth=2, label="true sonar")
    rays.plot([], [], color="tab:red", linestyle="--", label="predicted sonar")
    arrow = 25.0
    rays.annotate("", xy=(-arrow * math.sin(steer * math.pi / 4), arrow * math.cos(steer * math.pi / 4)),
                  xytext=(0, 0), arrowprops={"arrowstyle": "->", "color": "black", "linewidth": 2})
    rays.plot([], [], color="black", label=f"agent's steering {steer:+.2f}")
    rays.set_aspect("equal")
    rays.set_xlabel("m (right positive)")
    rays.set_ylabel("m ahead")
    rays.legend(fontsize=8, loc="lower right")
    rays.set_title(title)
    fig.tight_layout()
    save_figure(fig, path)


def plot_ray_errors(angles_deg: Sequence[float], errors_m: dict[str, Sequence[float]], path: str | Path,
                    title: str = "per-ray test error") -> None:
    """Mean absolute error (m) per ray over the ray angles, one line per model."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for label, errors in errors_m.items():
        ax.plot(angles_deg, errors, "o-", label=label)
    ax.set_xlabel("ray angle [deg] (left positive)")
    ax.set_ylabel("mean |error| [m]")
    ax.set_xticks([-90, -45, 0, 45, 90])
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    save_figure(fig, path)


# --- segmentation (racing.perception.segmentation.model) ---------------------------------------------
