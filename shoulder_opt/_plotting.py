"""matplotlib on the non-interactive Agg backend, with a clear error when it is not installed."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from shoulder_opt.errors import InputError, ShoulderOptError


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
    """Write the matplotlib figure ``fig`` to ``path`` (PNG at ``dpi``; ``.png`` appended to a name
    without a suffix, as matplotlib does), close it, return the path written.

    InputError (the figure closed, nothing written) for a suffix matplotlib cannot write."""
    out = Path(path)
    if not out.suffix:
        out = out.with_name(out.name + ".png")  # matplotlib would append it too: the path it writes
    supported = fig.canvas.get_supported_filetypes()
    if out.suffix[1:].lower() not in supported:
        pyplot().close(fig)
        raise InputError(
            f"cannot write a figure to {str(out)!r}: its suffix {out.suffix!r} is not an image format "
            f"(supported: {', '.join('.' + ext for ext in sorted(supported))})"
        )
    fig.savefig(out, dpi=dpi)
    pyplot().close(fig)
    return out
