"""Checks of a command's output paths, made before any work starts (one line naming the option).

Why here: `sim`, `record`, `replay`, `analyze` and the telemetry tools write files; each refuses a
missing folder, an unknown suffix and an existing file (unless --overwrite) the same way, before a
run of minutes ends in a traceback or silently replaces a recording.
"""

from __future__ import annotations

from pathlib import Path

from .errors import UserError


def check_output(path: Path | None, overwrite: bool, option: str) -> None:
    """Refuse an output whose folder is missing or that exists (unless `overwrite`)."""
    if path is None:
        return
    if not path.parent.exists():
        raise UserError(f"{option} {path}: directory {path.parent} does not exist")
    if path.exists() and not overwrite:
        raise UserError(f"{option} {path}: file exists (give --overwrite to replace it)")


def figure_formats() -> tuple[str, ...]:
    """The suffixes matplotlib can save (its own list: png, pdf, svg, jpg with Pillow, ...)."""
    from matplotlib.backend_bases import FigureCanvasBase

    return tuple(f".{name}" for name in sorted(FigureCanvasBase.get_supported_filetypes()))


def check_figure(path: Path | None, option: str) -> None:
    """Refuse a figure path whose folder is missing or whose suffix matplotlib cannot write."""
    if path is None:
        return
    if not path.parent.exists():
        raise UserError(f"{option} {path}: directory {path.parent} does not exist")
    formats = figure_formats()
    if path.suffix.lower() not in formats:
        raise UserError(f"{option} {path}: figure format {path.suffix or '(none)'} unknown "
                        f"(use one of {', '.join(formats)})")
