"""Matplotlib figures written headless and atomically."""

from __future__ import annotations

from pathlib import Path
from racing.atomic import atomic_path


def pyplot():
    """matplotlib.pyplot on the non-interactive Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str | Path, dpi: int = 120) -> None:
    """Save ``fig`` to ``path`` through a temp file and a rename, then close it."""
    try:
        with atomic_path(path, suffix=Path(path).suffix) as tmp:  # matplotlib reads the format from the name
            fig.savefig(tmp, dpi=dpi)
    finally:
        pyplot().close(fig)
