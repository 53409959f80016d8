"""In-process and on-disk caches of land rasters and clipped coastline polygons (docs/coastline.md)."""
from __future__ import annotations

import logging
import os
from collections import OrderedDict
from pathlib import Path

import numpy as np

from solver.boundaries_raster import LandRaster

log = logging.getLogger("forecast.coast")

CACHE_VERSION = 1
_MEMORY_CACHE: OrderedDict = OrderedDict()
_MEMORY_CACHE_SIZE = 8

def _remember(key, value) -> None:
    _MEMORY_CACHE[key] = value
    while len(_MEMORY_CACHE) > _MEMORY_CACHE_SIZE:
        _MEMORY_CACHE.popitem(last=False)


def _cache_dir(cache_dir) -> Path:
    if cache_dir is not None:
        return Path(cache_dir)
    env = os.environ.get("ICEDRIFT_CACHE_DIR")
    return Path(env) if env else Path.home() / ".cache" / "icedrift"


def _load_raster(path: Path) -> LandRaster | None:
    if not path.is_file():
        return None
    try:
        with np.load(path) as npz:
            return LandRaster(float(npz["x0"]), float(npz["y0"]), float(npz["dx"]), float(npz["dy"]),
                              npz["land"].astype(np.uint8), npz["distance"].astype(np.float64))
    except (OSError, ValueError, KeyError) as exc:
        log.warning("ignoring unreadable land raster cache %s: %s", path, exc)
        return None


def _save_npz(path: Path, arrays: dict) -> None:
    """Write atomically (temporary name, then rename); a cache that cannot be written is skipped."""
    _write_atomic(path, lambda fh: np.savez(fh, **arrays))


def _save_bytes(path: Path, data: bytes) -> None:
    _write_atomic(path, lambda fh: fh.write(data))


def _write_atomic(path: Path, write) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        with open(tmp, "wb") as fh:
            write(fh)
        os.replace(tmp, path)
    except OSError as exc:
        log.warning("could not write cache file %s: %s", path, exc)
