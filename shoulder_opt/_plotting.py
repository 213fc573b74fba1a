"""matplotlib on the non-interactive Agg backend, with a clear error when it is not installed."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from shoulder_opt.errors import ShoulderOptError


class PlottingUnavailable(ShoulderOptError, ImportError):
    """matplotlib is needed for plots: ``pip install "shoulder_opt[plot]"``."""


def pyplot() -> Any:
    """``matplotlib.pyplot`` with the Agg backend (PNG files, no screen needed)."""
    try:
        import matplotlib
    except ImportError as exc:
        raise PlottingUnavailable('plots need matplotlib: pip install "shoulder_opt[plot]" (or [all])') from exc
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: str | Path, dpi: int = 90) -> Path:
    """Write the matplotlib figure ``fig`` to ``path`` (PNG at ``dpi``), close it, return the path."""
    fig.savefig(path, dpi=dpi)
    pyplot().close(fig)
    return Path(path)
