"""The scene's land raster in its local projection and the distance to the coast.

A cell is land when its centre lies inside a land polygon (even-odd scanline fill in
numba). The distance to the coast is the Euclidean distance transform
(``scipy.ndimage.distance_transform_edt``) from each cell centre to the nearest
coastal cell centre, -/+ half a cell, because the coast lies on the cell boundary.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from numba import njit, prange
from scipy import ndimage

from forecast.errors import SceneError
from forecast.projection import LocalProjection
from solver.boundaries_raster import LandRaster

from .cache import _MEMORY_CACHE, _cache_dir, _load_raster, _remember, _save_npz
from .geometry import _cache_key, _check_bbox, _source_kind
from .gshhs import _gshhs_rings, _polygons, clamp_ring
from .maskfile import _mask_on_raster

RASTER_MARGIN_M = 5000.0        # the raster extends this far beyond the projected box
NO_COAST_DISTANCE_M = 1e12      # distance reported when the raster has no coast at all


@njit(cache=True)
def _edge_flags(xs, ys, ring_start, x0, y0, dx, dy, ny, nx, flags):
    """Mark, for each ring edge crossing a row of cell centres, the first cell whose
    centre lies east of the crossing (even-odd scanline fill, half-open in y)."""
    for r in range(ring_start.shape[0] - 1):
        first, last = ring_start[r], ring_start[r + 1]
        for k in range(first, last):
            k1 = k + 1 if k + 1 < last else first
            xa, ya, xb, yb = xs[k], ys[k], xs[k1], ys[k1]
            if ya == yb:
                continue
            y_low, y_high = min(ya, yb), max(ya, yb)
            j_first = max(0, int(np.ceil((y_low - y0) / dy - 0.5)))
            j_last = min(ny - 1, int(np.ceil((y_high - y0) / dy - 0.5)) - 1)
            for j in range(j_first, j_last + 1):
                yc = y0 + (j + 0.5) * dy
                xc = xa + (yc - ya) * (xb - xa) / (yb - ya)
                i = int(np.ceil((xc - x0) / dx - 0.5))
                if i < 0:
                    i = 0
                if i < nx:
                    flags[j, i] ^= 1


@njit(cache=True, parallel=True)
def _fill_rows(flags, land):
    for j in prange(flags.shape[0]):
        inside = 0
        for i in range(flags.shape[1]):
            inside ^= flags[j, i]
            land[j, i] = inside


def polygon_rings(geometry) -> list[np.ndarray]:
    """Exterior and interior rings (n, 2) of a (Multi)Polygon, without the closing point."""
    rings = []
    for polygon in _polygons(geometry):
        for ring in (polygon.exterior, *polygon.interiors):
            rings.append(np.asarray(ring.coords)[:-1])
    return rings


def rasterise(rings, x0: float, y0: float, dx: float, dy: float, ny: int, nx: int) -> np.ndarray:
    """Cells (uint8, 1 = inside) whose centre is inside the rings by the even-odd rule.

    rings: list of (n, 2) arrays in the raster's coordinates (m), or a (Multi)Polygon.
    """
    if not isinstance(rings, list):
        rings = polygon_rings(rings)
    rings = [r for r in rings if len(r) >= 3]
    flags = np.zeros((ny, nx), np.uint8)
    land = np.zeros((ny, nx), np.uint8)
    if rings:
        starts = np.concatenate([[0], np.cumsum([len(r) for r in rings])]).astype(np.int64)
        xy = np.concatenate(rings)
        _edge_flags(np.ascontiguousarray(xy[:, 0]), np.ascontiguousarray(xy[:, 1]), starts,
                    x0, y0, dx, dy, ny, nx, flags)
        _fill_rows(flags, land)
    return land


def distance_to_coast(land: np.ndarray, dx: float, dy: float) -> np.ndarray:
    """Distance (m) from each cell centre to the coast, positive on both sides.

    One Euclidean distance transform to the centres of the coastal land cells (land
    cells with a water neighbour): a water cell's nearest land cell is always such a
    cell, so ``d_water = EDT - c/2`` is exact for the raster (c = min(dx, dy), the coast
    lying on the cell boundary); on land ``d_land = EDT + c/2``, within half a cell.
    With no coast in the raster every cell gets NO_COAST_DISTANCE_M.
    """
    n_land = int(land.sum())
    if n_land == 0 or n_land == land.size:
        return np.full(land.shape, NO_COAST_DISTANCE_M)
    is_land = land != 0
    water_next = np.zeros_like(is_land)
    water_next[1:, :] |= ~is_land[:-1, :]
    water_next[:-1, :] |= ~is_land[1:, :]
    water_next[:, 1:] |= ~is_land[:, :-1]
    water_next[:, :-1] |= ~is_land[:, 1:]
    coastal_land = is_land & water_next
    del water_next
    # the feature transform (int32 indices of the nearest coastal land cell), then the
    # distances row block by row block: scipy's own distance output would hold int64
    # index grids for the whole raster at once
    nearest = ndimage.distance_transform_edt(~coastal_land, return_distances=False, return_indices=True)
    del coastal_land
    half = 0.5 * min(dx, dy)
    distance = np.empty(land.shape)
    columns = np.arange(land.shape[1])
    block = 256
    for j0 in range(0, land.shape[0], block):
        rows = np.arange(j0, min(j0 + block, land.shape[0]))[:, None]
        d = np.hypot((nearest[0, rows[:, 0]] - rows) * dy, (nearest[1, rows[:, 0]] - columns[None, :]) * dx)
        distance[rows[:, 0]] = np.where(is_land[rows[:, 0]], d + half, d - half)
    return distance


def raster_extent(bbox, projection: LocalProjection, cell_m: float, margin_m: float = RASTER_MARGIN_M):
    """Projected rectangle (x0, y0, nx, ny) that holds the lon/lat box plus ``margin_m``,
    snapped to whole cells."""
    x_min, y_min, x_max, y_max = projection.box_extent(bbox, 65)
    x0 = np.floor((x_min - margin_m) / cell_m) * cell_m
    y0 = np.floor((y_min - margin_m) / cell_m) * cell_m
    nx = int(np.ceil((x_max + margin_m - x0) / cell_m))
    ny = int(np.ceil((y_max + margin_m - y0) / cell_m))
    return float(x0), float(y0), nx, ny


def _lonlat_box_of(projection: LocalProjection, x0, y0, x1, y1):
    t = np.linspace(0.0, 1.0, 65)
    x = np.concatenate([x0 + (x1 - x0) * t, np.full(65, x1), x1 - (x1 - x0) * t, np.full(65, x0)])
    y = np.concatenate([np.full(65, y0), y0 + (y1 - y0) * t, np.full(65, y1), y1 - (y1 - y0) * t])
    lon, lat = projection.inverse(x, y)
    return float(lon.min()), float(lat.min()), float(lon.max()), float(lat.max())


def land_raster(bbox, projection: LocalProjection, source: str | Path = "gshhg", cell_m: float = 250.0,
                cache_dir: str | Path | None = None, margin_m: float = RASTER_MARGIN_M) -> LandRaster:
    """The scene's land mask and distance to coast on a ``cell_m`` grid in ``projection``.

    bbox: [lon_min, lat_min, lon_max, lat_max], degrees; the raster covers its projected
    footprint plus ``margin_m`` (m). source: "gshhg", "none" or a NetCDF mask path.
    cache_dir: on-disk cache folder (default ``$ICEDRIFT_CACHE_DIR`` or ~/.cache/icedrift).
    """
    bbox = _check_bbox(bbox)
    if not cell_m > 0.0:
        raise SceneError("domain.land_cell_m", f"must be positive, got {cell_m}")
    kind = _source_kind(source)
    x0, y0, nx, ny = raster_extent(bbox, projection, cell_m, margin_m)
    if nx * ny > 60_000_000:
        raise SceneError("domain.land_cell_m", f"a {cell_m} m land raster over this box has {nx}x{ny} cells; "
                         "use a larger cell")
    if kind == "none":
        return LandRaster(x0, y0, cell_m, cell_m, np.zeros((ny, nx), np.uint8),
                          np.full((ny, nx), NO_COAST_DISTANCE_M))
    key = _cache_key(bbox, projection, kind, source, cell_m, margin_m)
    if key in _MEMORY_CACHE:
        _MEMORY_CACHE.move_to_end(key)
        return _MEMORY_CACHE[key]
    folder = _cache_dir(cache_dir)
    cache_file = folder / f"land_{key}.npz"
    raster = _load_raster(cache_file)
    if raster is None:
        raster = _build_raster(bbox, projection, kind, source, x0, y0, cell_m, nx, ny)
        _save_npz(cache_file, {"x0": raster.x0, "y0": raster.y0, "dx": raster.dx, "dy": raster.dy,
                               "land": raster.land, "distance": raster.distance.astype(np.float32)})
    _remember(key, raster)
    return raster



def _build_raster(bbox, projection, kind, source, x0, y0, cell_m, nx, ny) -> LandRaster:
    if kind == "gshhg":
        lonlat_box = _lonlat_box_of(projection, x0, y0, x0 + nx * cell_m, y0 + ny * cell_m)
        pad = 0.01
        lonlat_box = (lonlat_box[0] - pad, lonlat_box[1] - pad, lonlat_box[2] + pad, lonlat_box[3] + pad)
        rings = []
        for ring in _gshhs_rings(lonlat_box):
            clamped = clamp_ring(ring, lonlat_box)
            rings.append(np.column_stack(projection.forward(clamped[:, 0], clamped[:, 1])))
        land = rasterise(rings, x0, y0, cell_m, cell_m, ny, nx)
    else:
        land = _mask_on_raster(Path(source), bbox, projection, x0, y0, cell_m, nx, ny)
    return LandRaster(x0, y0, cell_m, cell_m, land, distance_to_coast(land, cell_m, cell_m))


def is_land(raster: LandRaster, x, y) -> np.ndarray:
    """True where projected points (m) fall in a land cell; points outside the raster are water."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    ny, nx = raster.land.shape
    i = np.floor((x - raster.x0) / raster.dx)
    j = np.floor((y - raster.y0) / raster.dy)
    inside = (i >= 0) & (i < nx) & (j >= 0) & (j < ny)
    result = np.zeros(x.shape, dtype=bool)
    result[inside] = raster.land[j[inside].astype(np.int64), i[inside].astype(np.int64)] != 0
    return result
