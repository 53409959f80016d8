"""Land and water as lon/lat polygons, clipped to a scene box."""
from __future__ import annotations

import hashlib
import json
import logging
from pathlib import Path

import shapely
from shapely.errors import GEOSException

from forecast.errors import SceneError

from .cache import _MEMORY_CACHE, CACHE_VERSION, _cache_dir, _remember, _save_bytes
from .gshhs import GEOMETRY_MARGIN_DEG, _gshhs_land, gshhs_data_dir
from .maskfile import _mask_polygons, _read_mask_file

log = logging.getLogger("forecast.coast")

def _check_bbox(bbox) -> tuple[float, float, float, float]:
    try:
        lon_min, lat_min, lon_max, lat_max = (float(v) for v in bbox)
    except (TypeError, ValueError):
        raise SceneError("domain.bbox", f"must be [lon_min, lat_min, lon_max, lat_max], got {bbox!r}") from None
    if not (lon_min < lon_max and lat_min < lat_max and -90.0 <= lat_min and lat_max <= 90.0):
        raise SceneError("domain.bbox", f"needs lon_min < lon_max and -90 <= lat_min < lat_max <= 90, got {bbox!r}")
    return lon_min, lat_min, lon_max, lat_max


def land_geometry(bbox, source: str | Path = "gshhg", margin_deg: float = GEOMETRY_MARGIN_DEG):
    """Land in lon/lat degrees, clipped to ``bbox`` widened by ``margin_deg``.

    Returns a shapely MultiPolygon (empty for ``source="none"``). For a mask file the
    land cells of the file's grid are merged into polygons.
    """
    lon_min, lat_min, lon_max, lat_max = _check_bbox(bbox)
    box = (lon_min - margin_deg, max(-90.0, lat_min - margin_deg), lon_max + margin_deg, min(90.0, lat_max + margin_deg))
    kind = _source_kind(source)
    if kind == "none":
        return shapely.MultiPolygon()
    if kind == "file":
        return _mask_polygons(_read_mask_file(Path(source), box), box)
    key = "geometry-" + _cache_key(box, None, kind, source, 0.0, 0.0)
    if key in _MEMORY_CACHE:
        return _MEMORY_CACHE[key]
    cache_file = _cache_dir(None) / f"land_{key}.wkb"
    geometry = None
    if cache_file.is_file():
        try:
            geometry = shapely.from_wkb(cache_file.read_bytes())
        except (OSError, GEOSException) as exc:
            log.warning("ignoring unreadable coastline cache %s: %s", cache_file, exc)
    if geometry is None:
        geometry = _gshhs_land(box)
        _save_bytes(cache_file, shapely.to_wkb(geometry))
    _remember(key, geometry)
    return geometry


def water_geometry(bbox, source: str | Path = "gshhg"):
    """Water inside ``bbox`` (lon/lat degrees): the box minus the land, for clipping ice edges."""
    lon_min, lat_min, lon_max, lat_max = _check_bbox(bbox)
    land = land_geometry(bbox, source)
    return shapely.difference(shapely.box(lon_min, lat_min, lon_max, lat_max), land)


def _source_kind(source) -> str:
    if isinstance(source, str) and source in ("gshhg", "none"):
        return source
    if isinstance(source, (str, Path)):
        return "file"
    raise SceneError("domain.land", f'must be "gshhg", "none" or a NetCDF path, got {source!r}')


def _cache_key(bbox, projection, kind, source, cell_m, margin_m) -> str:
    if kind == "gshhg":
        stat = (gshhs_data_dir() / "gshhs_f.dat").stat()
        identity = ["gshhg", stat.st_size, stat.st_mtime_ns]
    else:
        path = Path(source).resolve()
        stat = path.stat() if path.is_file() else None
        identity = [str(path), stat.st_size if stat else None, stat.st_mtime_ns if stat else None]
    centre = [projection.lon0, projection.lat0] if projection is not None else None
    payload = json.dumps([CACHE_VERSION, list(bbox), centre, cell_m, margin_m, identity])
    return hashlib.sha1(payload.encode()).hexdigest()[:20]
