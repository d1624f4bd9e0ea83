"""Figures of surface-class maps, the segmenter's and the Oracle's: the class colours, a frame with
its true and predicted masks, the confusion matrix, ground matrices and the segmenter's curves."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from racing.figures import pyplot, save_figure


CLASS_COLOURS = ("#9ecae1", "#404040", "#ffd92f", "#e41a1c", "#4daf4a", "#a65628")  # Surface order


def _class_cmap(n: int):
    from matplotlib.colors import ListedColormap

    return ListedColormap(CLASS_COLOURS[:n])


def plot_segmentation_sample(frames: np.ndarray, truth: np.ndarray, predicted: np.ndarray, path: str | Path,
                             title: str = "", classes: Sequence[str] | None = None) -> None:
    """Frame, true mask, predicted mask and the error map (severe errors: not drivable read as drivable)."""
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    from racing.perception.segmentation.metrics import DRIVABLE, NOT_DRIVABLE
    from racing.perception.segmentation.model import CLASSES

    classes = tuple(classes or CLASSES)
    plt = pyplot()
    fig, axes = plt.subplots(1, 4, figsize=(13, 3.9))
    cmap = _class_cmap(len(classes))
    axes[0].imshow(frames[-1], cmap="gray", vmin=0, vmax=255)
    axes[0].set_title("newest frame", fontsize=9)
    axes[1].imshow(truth, cmap=cmap, vmin=-0.5, vmax=len(classes) - 0.5, interpolation="nearest")
    axes[1].set_title("true mask", fontsize=9)
    axes[2].imshow(predicted, cmap=cmap, vmin=-0.5, vmax=len(classes) - 0.5, interpolation="nearest")
    axes[2].set_title("predicted mask", fontsize=9)
    severe = np.isin(truth, [classes.index(c) for c in NOT_DRIVABLE]) & \
        np.isin(predicted, [classes.index(c) for c in DRIVABLE])
    errors = np.where(truth == predicted, 0, np.where(severe, 2, 1))
    axes[3].imshow(errors, cmap=ListedColormap(["#f0f0f0", "#2171b5", "#cb181d"]), vmin=-0.5, vmax=2.5,
                   interpolation="nearest")
    wrong = int((truth != predicted).sum())
    axes[3].set_title(f"errors: {wrong} px ({wrong / truth.size:.1%}), severe {int(severe.sum())} px", fontsize=9)
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    fig.legend(handles=[Patch(color=c, label=n) for c, n in zip(CLASS_COLOURS, classes)]
               + [Patch(color="#2171b5", label="error"), Patch(color="#cb181d", label="severe error")],
               loc="lower center", ncol=len(classes) + 2, fontsize=8, frameon=False)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0.08, 1, 0.95))
    save_figure(fig, path)


def plot_confusion(confusion: np.ndarray, classes: Sequence[str], path: str | Path, title: str = "") -> None:
    """Left: the row-normalised confusion matrix (truth down, prediction across). Right (the
    paper's Fig. 8 analogue): where the pixels of the not-drivable classes go, log scale."""
    from racing.perception.segmentation.metrics import NOT_DRIVABLE

    plt = pyplot()
    confusion = np.asarray(confusion, dtype=np.float64)
    rows = confusion / np.maximum(confusion.sum(1, keepdims=True), 1)
    fig, (left, right) = plt.subplots(1, 2, figsize=(12, 4.8), gridspec_kw={"width_ratios": [1.1, 1]})
    image = left.imshow(rows, cmap="Blues", vmin=0, vmax=1)
    for t in range(len(classes)):
        for p in range(len(classes)):
            share = rows[t, p]
            left.text(p, t, f"{share:.3f}" if share >= 0.001 or share == 0 else f"{share:.0e}", ha="center",
                      va="center", fontsize=7, color="white" if share > 0.5 else "black")
    left.set_xticks(range(len(classes)), classes, rotation=30)
    left.set_yticks(range(len(classes)), classes)
    left.set_xlabel("predicted")
    left.set_ylabel("true")
    left.set_title(f"confusion (share of each true class) {title}", fontsize=9)
    fig.colorbar(image, ax=left, fraction=0.046)
    x = np.arange(len(classes))
    width = 0.8 / len(NOT_DRIVABLE)
    for k, name in enumerate(NOT_DRIVABLE):
        t = list(classes).index(name)
        right.bar(x + (k - (len(NOT_DRIVABLE) - 1) / 2) * width, np.maximum(rows[t], 1e-7), width,
                  label=f"true {name} ({int(confusion[t].sum()):,} px)", color=CLASS_COLOURS[t])
    right.set_yscale("log")
    right.set_ylim(1e-6, 1.5)
    right.set_xticks(x, classes, rotation=30)
    right.set_ylabel("share predicted as")
    right.set_title("where the not-drivable pixels go (road, marking, kerb: severe)", fontsize=9)
    right.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)


def plot_ground_matrices(matrices: dict[str, np.ndarray], classes: Sequence[str], path: str | Path) -> None:
    """Ground matrices side by side (the paper's Fig. 7), truth down, prediction across."""
    plt = pyplot()
    fig, axes = plt.subplots(1, len(matrices), figsize=(5.4 * len(matrices), 4.6), squeeze=False)
    for ax, (label, matrix) in zip(axes[0], matrices.items()):
        matrix = np.asarray(matrix, dtype=np.float64)
        image = ax.imshow(matrix, cmap="magma_r", vmin=0, vmax=max(1.0, float(matrix.max())))
        for t in range(len(classes)):
            for p in range(len(classes)):
                ax.text(p, t, f"{matrix[t, p]:.2f}", ha="center", va="center", fontsize=8,
                        color="white" if matrix[t, p] > 0.6 * max(1.0, matrix.max()) else "black")
        ax.set_xticks(range(len(classes)), classes, rotation=30)
        ax.set_yticks(range(len(classes)), classes)
        ax.set_xlabel("predicted")
        ax.set_ylabel("true")
        ax.set_title(label, fontsize=10)
        fig.colorbar(image, ax=ax, fraction=0.046)
    fig.tight_layout()
    save_figure(fig, path)


def plot_segmentation_curves(history: Sequence[dict], path: str | Path, label: str) -> None:
    """Per epoch: train and dev loss; dev mIoU; dev severe-error rate."""
    plt = pyplot()
    epochs = [h["epoch"] for h in history]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    axes[0].plot(epochs, [h["train_loss"] for h in history], "o-", label="train")
    axes[0].plot(epochs, [h["dev_loss"] for h in history], "s-", label="dev")
    axes[0].set_yscale("log")
    axes[0].set_title(f"loss ({label})", fontsize=9)
    axes[0].legend()
    axes[1].plot(epochs, [h["dev_miou"] for h in history], "s-", color="tab:green")
    axes[1].set_title("dev mIoU", fontsize=9)
    axes[2].plot(epochs, [h["dev_severe_error_rate"] or 0.0 for h in history], "s-", color="tab:red")
    axes[2].set_title("dev severe-error rate (grass/barrier → road/marking/kerb)", fontsize=9)
    rounds = sorted({h.get("round", 1) for h in history})
    for ax in axes:
        ax.set_xlabel("epoch")
        for r in rounds[1:]:
            first = min(h["epoch"] for h in history if h.get("round", 1) == r)
            ax.axvline(first - 0.5, color="gray", linewidth=0.6, linestyle=":")
    fig.tight_layout()
    save_figure(fig, path)
