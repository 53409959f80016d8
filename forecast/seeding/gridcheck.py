"""Checks of the initial ice grid, its coastal gaps, and its own cell-sum ice volume."""
from __future__ import annotations

import numpy as np

from forecast.coast import is_land
from forecast.errors import InputError, SceneError
from solver.boundaries_raster import LandRaster

from .lattice import _cell_areas
from .sampler import _grid_step_m

CONCENTRATION = "sea_ice_area_fraction"
THICKNESS = "sea_ice_thickness"


def _coastal_gaps(lon_near, lat2d, concentration, land: LandRaster, projection) -> np.ndarray:
    """Grid cells without a concentration whose centre is on land or within 1.5 grid
    spacings of the coast: the product's land mask, which need not match the coastline."""
    x, y = projection.forward(lon_near, lat2d)
    step = _grid_step_m(lon_near, lat2d, projection)
    ny, nx = land.land.shape
    i = np.clip(np.floor((x - land.x0) / land.dx).astype(np.int64), 0, nx - 1)
    j = np.clip(np.floor((y - land.y0) / land.dy).astype(np.int64), 0, ny - 1)
    inside = (x >= land.x0) & (x < land.x0 + nx * land.dx) & (y >= land.y0) & (y < land.y0 + ny * land.dy)
    near_coast = inside & ((land.land[j, i] != 0) | (land.distance[j, i] < 1.5 * step))
    return ~np.isfinite(concentration) & near_coast


def _fill_nearest(values: np.ndarray, gaps: np.ndarray) -> np.ndarray:
    """Fill ``gaps`` with the value of the nearest finite cell (in grid index space)."""
    from scipy import ndimage

    valid = np.isfinite(values)
    if not valid.any():
        return values
    _, (jj, ii) = ndimage.distance_transform_edt(~valid, return_indices=True)
    filled = values.copy()
    filled[gaps] = values[jj[gaps], ii[gaps]]
    return filled


def _check_inputs(lon2d, lat2d, concentration, thickness, source, default_thickness_m):
    lon2d, lat2d = np.asarray(lon2d, np.float64), np.asarray(lat2d, np.float64)
    if lon2d.ndim == 1 and lat2d.ndim == 1:
        lon2d, lat2d = np.meshgrid(lon2d, lat2d)
    concentration = np.ma.filled(np.ma.asarray(concentration, dtype=np.float64), np.nan)
    if lon2d.shape != lat2d.shape or concentration.shape != lon2d.shape or lon2d.ndim != 2:
        raise InputError(source, f"concentration {concentration.shape} and coordinates lon {lon2d.shape}, "
                         f"lat {lat2d.shape} must be 2-D of one shape", variable=CONCENTRATION)
    if not (np.isfinite(lon2d).all() and np.isfinite(lat2d).all()):
        raise InputError(source, "grid coordinates contain NaN", variable="longitude/latitude")
    finite = concentration[np.isfinite(concentration)]
    if finite.size and (finite.min() < -1e-6 or finite.max() > 1.0 + 1e-6):
        raise InputError(source, f"concentration must be a fraction 0..1, found {finite.min()}..{finite.max()}",
                         variable=CONCENTRATION)
    if thickness is None:
        if default_thickness_m is None:
            raise InputError(source, "no sea_ice_thickness in the ice file and no ice.default_thickness_m",
                             variable=THICKNESS)
    else:
        thickness = np.ma.filled(np.ma.asarray(thickness, dtype=np.float64), np.nan)
        if thickness.shape != concentration.shape:
            raise InputError(source, f"thickness shape {thickness.shape} differs from concentration "
                             f"{concentration.shape}", variable=THICKNESS)
    if default_thickness_m is not None and not default_thickness_m > 0:
        raise SceneError("ice.default_thickness_m", f"must be positive, got {default_thickness_m}")
    return lon2d, lat2d, concentration, thickness


def _grid_integral(lon2d, lat2d, lon_near, concentration, thickness, default_thickness_m, bbox, min_concentration,
                   land, projection, source):
    """Sum of A h * cell area over grid cells whose centre is inside the box, on water
    and at or above the threshold; InputError for NaN inside the ice area."""
    lon_min, lat_min, lon_max, lat_max = bbox
    x, y = projection.forward(lon_near, lat2d)
    usable = ((lon_near >= lon_min) & (lon_near <= lon_max) & (lat2d >= lat_min) & (lat2d <= lat_max)
              & ~is_land(land, x, y))
    c = concentration
    ice = usable & (np.nan_to_num(c, nan=-1.0) >= min_concentration)
    missing = usable & ~np.isfinite(c)
    if missing.any() and ice.any():
        padded = np.pad(ice, 1)
        beside_ice = np.zeros_like(ice)
        for dj in (-1, 0, 1):
            for di in (-1, 0, 1):
                beside_ice |= padded[1 + dj:padded.shape[0] - 1 + dj, 1 + di:padded.shape[1] - 1 + di]
        holes = missing & beside_ice
        if holes.any():
            j, i = np.argwhere(holes)[0]
            raise InputError(source, f"NaN inside the ice area: {int(holes.sum())} water cells without a value next "
                             f"to ice, first at lon {lon_near[j, i]:.4f}, lat {lat2d[j, i]:.4f}", variable=CONCENTRATION)
    h = thickness if thickness is not None else np.full(c.shape, np.nan)
    no_h = ice & ~np.isfinite(h)
    if no_h.any():
        if default_thickness_m is None:
            j, i = np.argwhere(no_h)[0]
            raise InputError(source, f"NaN inside the ice area: {int(no_h.sum())} ice cells without a thickness, "
                             f"first at lon {lon_near[j, i]:.4f}, lat {lat2d[j, i]:.4f}", variable=THICKNESS)
        h = np.where(no_h, default_thickness_m, h)
    area = _cell_areas(lon2d, lat2d, projection)
    volume = float(np.sum(np.where(ice, c * h * area, 0.0)))
    return volume
