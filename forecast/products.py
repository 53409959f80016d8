"""The products of a forecast run (shared CONTRACT.md "Products"): file name -> media type.

The same names are the run folder's files and the HTTP product names. PNG figures
that come with ``report.html`` are listed in :data:`FIGURES`.
"""
from __future__ import annotations

from pathlib import Path

PRODUCTS: dict[str, str] = {
    "fields.nc": "application/x-netcdf",
    "particles.nc": "application/x-netcdf",
    "particles.geojson": "application/geo+json",
    "ice_edge.geojson": "application/geo+json",
    "report.json": "application/json",
    "report.html": "text/html",
    "run.json": "application/json",
    "map.png": "image/png",
    "timeseries.png": "image/png",
}

#: figures written with report.html
FIGURES: tuple[str, ...] = ("map.png", "timeseries.png")

#: folder inside the run folder that holds partial products and checkpoints while a run computes
WORK_DIR = ".work"


def media_type(name: str) -> str:
    """Media type of a product; KeyError names an unknown product."""
    try:
        return PRODUCTS[name]
    except KeyError:
        raise KeyError(f"unknown product {name!r}; known: {sorted(PRODUCTS)}") from None


def make_run_folder(out_dir: Path) -> list[Path]:
    """Create the run folder and any missing parents; returns the folders this made,
    deepest first (for :func:`remove_made_folders`). InputError names a path that cannot
    be a run folder: an existing file, or one that cannot be made."""
    from forecast.errors import InputError

    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(str(out_dir), "cannot be the run folder: it exists and is not a folder")
    made = []
    folder = out_dir
    while not folder.exists() and not folder.is_symlink() and folder != folder.parent:
        made.append(folder)
        folder = folder.parent
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(str(out_dir), f"cannot make the run folder: {exc.strerror or exc}") from None
    return made


def remove_made_folders(made: list[Path]) -> None:
    """After a run that failed on bad input or was cancelled: remove the folders
    :func:`make_run_folder` made, where the run left them empty."""
    for folder in made:
        try:
            folder.rmdir()
        except OSError:
            return
