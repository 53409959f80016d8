"""The particle lattice (metres or degrees), its cells' sub-samples and cell areas."""
from __future__ import annotations

import numpy as np

from forecast.coast import raster_extent
from forecast.errors import InputError, SceneError
from forecast.projection import LocalProjection
from forecast.readers.geometry import wrap_longitude


def _cell_areas(lon2d, lat2d, projection: LocalProjection) -> np.ndarray:
    """Area (m2) of each grid cell in the local projection, cell corners halfway
    between nodes (linear extrapolation at the edges)."""
    x, y = projection.forward(lon2d, lat2d)

    def corners(a):
        if a.shape[0] == 1 or a.shape[1] == 1:
            return None
        p = np.pad(a, 1, mode="reflect", reflect_type="odd")
        return 0.25 * (p[:-1, :-1] + p[1:, :-1] + p[:-1, 1:] + p[1:, 1:])

    cx, cy = corners(x), corners(y)
    if cx is None:
        raise InputError(None, f"the ice grid must have at least 2 x 2 points, has {lon2d.shape}")
    # shoelace over the four corners of each cell
    x00, x10, x11, x01 = cx[:-1, :-1], cx[:-1, 1:], cx[1:, 1:], cx[1:, :-1]
    y00, y10, y11, y01 = cy[:-1, :-1], cy[:-1, 1:], cy[1:, 1:], cy[1:, :-1]
    area = 0.5 * np.abs((x00 * y10 - x10 * y00) + (x10 * y11 - x11 * y10)
                        + (x11 * y01 - x01 * y11) + (x01 * y00 - x00 * y01))
    return area


def _lattice(bbox, projection, spacing_m, spacing_deg):
    """Lattice nodes (lon, lat, x, y) whose cells reach the box, and whether each node is
    inside it: integer multiples of spacing_deg in lon/lat, or of spacing_m in the local
    projection (origin at the scene centre)."""
    lon_min, lat_min, lon_max, lat_max = bbox
    if spacing_deg is not None:
        lon_c = _multiples(lon_min - spacing_deg, lon_max + spacing_deg, spacing_deg)
        lat_c = _multiples(lat_min - spacing_deg, lat_max + spacing_deg, spacing_deg)
        lon, lat = (a.ravel() for a in np.meshgrid(lon_c, lat_c))
        x, y = projection.forward(lon, lat)
    else:
        x0, y0, nx, ny = raster_extent(bbox, projection, spacing_m, margin_m=2 * spacing_m)
        xs = _multiples(x0, x0 + nx * spacing_m, spacing_m)
        ys = _multiples(y0, y0 + ny * spacing_m, spacing_m)
        x, y = (a.ravel() for a in np.meshgrid(xs, ys))
        lon, lat = projection.inverse(x, y)
        lon = wrap_longitude(lon, 0.5 * (lon_min + lon_max))
    inside = (lon >= lon_min) & (lon <= lon_max) & (lat >= lat_min) & (lat <= lat_max)
    if not inside.any():
        key = "ice.spacing_deg" if spacing_deg is not None else "ice.spacing_m"
        raise SceneError(key, f"the spacing puts no particle inside the box {list(bbox)}")
    return lon, lat, x, y, inside


def _multiples(low, high, step):
    """Integer multiples of step in [low, high] (a lattice that does not depend on the box)."""
    first, last = int(np.ceil(low / step - 1e-9)), int(np.floor(high / step + 1e-9))
    return np.arange(first, last + 1) * step


def _subsamples(lon, lat, x, y, projection, spacing_m, spacing_deg, n):
    """n x n sub-sample points of each node's cell: arrays (nodes, n*n) of lon, lat,
    x, y and the sub-sample areas (m2)."""
    offsets = (np.arange(n) + 0.5) / n - 0.5
    ox, oy = (a.ravel() for a in np.meshgrid(offsets, offsets))
    if spacing_deg is not None:
        sub_lon = lon[:, None] + ox[None, :] * spacing_deg
        sub_lat = lat[:, None] + oy[None, :] * spacing_deg
        sx, sy = projection.forward(sub_lon, sub_lat)
        half = 0.5 * spacing_deg
        cx, cy = projection.forward(np.stack([lon - half, lon + half, lon + half, lon - half]),
                                    np.stack([lat - half, lat - half, lat + half, lat + half]))
        cell_area = 0.5 * np.abs(sum(cx[k] * cy[(k + 1) % 4] - cx[(k + 1) % 4] * cy[k] for k in range(4)))
        return sub_lon, sub_lat, sx, sy, np.repeat((cell_area / n**2)[:, None], n * n, axis=1), cell_area
    sx = x[:, None] + ox[None, :] * spacing_m
    sy = y[:, None] + oy[None, :] * spacing_m
    sub_lon, sub_lat = projection.inverse(sx, sy)
    sub_lon = wrap_longitude(sub_lon, float(np.mean(lon)))
    cell_area = np.full(lon.shape, spacing_m * spacing_m)
    return sub_lon, sub_lat, sx, sy, np.full(sx.shape, spacing_m * spacing_m / n**2), cell_area


def _spacing_m(lon, lat, x, y, projection, spacing_m, spacing_deg):
    if spacing_deg is None:
        return float(spacing_m), float(spacing_m)
    lon0, lat0 = float(np.mean(lon)), float(np.mean(lat))
    xa, ya = projection.forward(np.array([lon0 - 0.5 * spacing_deg, lon0 + 0.5 * spacing_deg, lon0, lon0]),
                                np.array([lat0, lat0, lat0 - 0.5 * spacing_deg, lat0 + 0.5 * spacing_deg]))
    return float(np.hypot(xa[1] - xa[0], ya[1] - ya[0])), float(np.hypot(xa[3] - xa[2], ya[3] - ya[2]))
