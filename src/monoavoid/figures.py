"""Saving matplotlib figures atomically (Agg backend, headless)."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def figure_suffixes() -> tuple[str, ...]:
    """The file endings matplotlib can write here (.png, .pdf, .svg, .jpg, ...)."""
    from matplotlib.figure import Figure

    return tuple(sorted(f".{ext}" for ext in Figure().canvas.get_supported_filetypes()))


def check_figure_path(path: str | Path, flag: str = "--out") -> Path:
    """`path` if it names an image file matplotlib writes; else a ValueError saying what to pass (checked before a
    command flies or computes anything, so a typo costs nothing)."""
    path = Path(path)
    suffixes = figure_suffixes()
    if path.suffix.lower() not in suffixes:
        raise ValueError(f"{flag} {path}: a figure file is needed, ending in one of {', '.join(suffixes)} "
                         f"(e.g. {flag} {path.with_suffix('.png') if path.suffix else path / 'figure.png'})")
    return path


def pyplot() -> Any:
    """matplotlib.pyplot on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: str | Path, dpi: int = 100) -> Path:
    """Write `fig` to `path` through a temp file and a rename, then close it."""
    path = check_figure_path(path, "figure path")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp" + path.suffix)
    fig.savefig(tmp, dpi=dpi)
    pyplot().close(fig)
    tmp.replace(path)
    return path
