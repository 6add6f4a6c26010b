"""Writing matplotlib figures: one helper every package's reports use (atomic PNGs)."""
from __future__ import annotations

from pathlib import Path

from common.files import atomic


def save_figure(fig, path: str | Path, dpi: int = 110) -> Path:
    """Write a matplotlib figure as PNG atomically (nothing half-written at `path`), then close it."""
    import matplotlib.pyplot as plt
    path = Path(path)
    try:
        with atomic(path, ".png") as tmp:
            fig.savefig(tmp, dpi=dpi)
    finally:
        plt.close(fig)
    return path
