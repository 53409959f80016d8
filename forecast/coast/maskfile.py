"""User land-mask files: NetCDF ``land_binary_mask`` (1 land, 0 water; a fractional mask such as ERA5 ``lsm`` is land where >= 0.5)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import shapely

from forecast.errors import InputError
from forecast.readers.geometry import wrap_longitude

from .gshhs import GEOMETRY_MARGIN_DEG, _polygons


def _read_mask_file(path: Path, box):
    """(lon, lat, mask) from a NetCDF land_binary_mask file; 1-D or 2-D coordinates."""
    import netCDF4

    if not path.is_file():
        raise InputError(path, "land mask file does not exist")
    try:
        ds = netCDF4.Dataset(path)
    except OSError as exc:
        raise InputError(path, f"cannot be read as NetCDF ({exc})") from None
    with ds:
        names = list(ds.variables)
        var = next((ds.variables[n] for n in names
                    if getattr(ds.variables[n], "standard_name", None) == "land_binary_mask"), None)
        if var is None:
            var = next((ds.variables[n] for n in ("land_binary_mask", "lsm", "landmask", "land_sea_mask", "mask")
                        if n in ds.variables), None)
        if var is None:
            raise InputError(path, f"no land mask variable (standard_name land_binary_mask); found {names}",
                             variable="land_binary_mask")
        lon = _coordinate(ds, path, ("longitude",), ("lon", "longitude", "nav_lon", "x"))
        lat = _coordinate(ds, path, ("latitude",), ("lat", "latitude", "nav_lat", "y"))
        try:
            values = np.ma.filled(np.ma.asarray(var[:], dtype=np.float64), np.nan)
        except (OSError, RuntimeError, ValueError) as exc:
            raise InputError(path, f"cannot be read ({exc})", variable=var.name) from None
        while values.ndim > 2 and values.shape[0] == 1:
            values = values[0]
        if values.ndim != 2:
            raise InputError(path, f"must be 2-D (lat, lon) after dropping length-1 dimensions, has shape {values.shape}",
                             variable=var.name)
        if np.isnan(values).any():
            raise InputError(path, f"has {int(np.isnan(values).sum())} missing values", variable=var.name)
        if values.min() < 0.0 or values.max() > 1.0:
            raise InputError(path, f"values must lie in 0..1 (1 land), found {values.min()}..{values.max()}",
                             variable=var.name)
        if lon.ndim == 1 and lat.ndim == 1:
            if values.shape == (lon.size, lat.size) and lon.size != lat.size:
                values = values.T
            if values.shape != (lat.size, lon.size):
                raise InputError(path, f"shape {values.shape} does not match lat {lat.size} x lon {lon.size}",
                                 variable=var.name)
            lon2d, lat2d = np.meshgrid(lon, lat)
        else:
            lon2d, lat2d = np.broadcast_to(lon, values.shape), np.broadcast_to(lat, values.shape)
        lon2d = wrap_longitude(lon2d, 0.5 * (box[0] + box[2]))
        _check_mask_covers(path, var.name, lon2d, lat2d, box)
        return lon2d, lat2d, (values >= 0.5).astype(np.uint8)


def _coordinate(ds, path, standard_names, names):
    for n, v in ds.variables.items():
        if getattr(v, "standard_name", None) in standard_names:
            return np.asarray(v[:], dtype=np.float64)
    for n in names:
        if n in ds.variables:
            return np.asarray(ds.variables[n][:], dtype=np.float64)
    raise InputError(path, f"no {standard_names[0]} coordinate; found {list(ds.variables)}", variable=standard_names[0])


def _check_mask_covers(path, name, lon2d, lat2d, box):
    lon_step = np.nanmax(np.abs(np.diff(lon2d, axis=-1))) if lon2d.shape[-1] > 1 else 0.0
    lat_step = np.nanmax(np.abs(np.diff(lat2d, axis=0))) if lat2d.shape[0] > 1 else 0.0
    have = (lon2d.min() - lon_step / 2, lat2d.min() - lat_step / 2, lon2d.max() + lon_step / 2, lat2d.max() + lat_step / 2)
    margin = GEOMETRY_MARGIN_DEG + 1e-9
    want = (box[0] + margin, box[1] + margin, box[2] - margin, box[3] - margin)
    if want[0] < have[0] or want[1] < have[1] or want[2] > have[2] or want[3] > have[3]:
        raise InputError(path, f"covers lon {have[0]:.3f}..{have[2]:.3f}, lat {have[1]:.3f}..{have[3]:.3f}, "
                         f"not the scene box lon {want[0]:.3f}..{want[2]:.3f}, lat {want[1]:.3f}..{want[3]:.3f}",
                         variable=name)


def _mask_on_raster(path: Path, bbox, projection, x0, y0, cell_m, nx, ny) -> np.ndarray:
    """Nearest-neighbour resampling of the mask file onto the raster cell centres."""
    from scipy.spatial import cKDTree

    lon2d, lat2d, mask = _read_mask_file(path, bbox)
    xs = x0 + (np.arange(nx) + 0.5) * cell_m
    ys = y0 + (np.arange(ny) + 0.5) * cell_m
    xc, yc = np.meshgrid(xs, ys)
    lon_c, lat_c = projection.inverse(xc.ravel(), yc.ravel())
    tree = cKDTree(_unit_vectors(lon2d.ravel(), lat2d.ravel()))
    _, nearest = tree.query(_unit_vectors(lon_c, lat_c))
    return mask.ravel()[nearest].reshape(ny, nx).astype(np.uint8)


def _unit_vectors(lon, lat):
    lon_r, lat_r = np.radians(lon), np.radians(lat)
    return np.column_stack([np.cos(lat_r) * np.cos(lon_r), np.cos(lat_r) * np.sin(lon_r), np.sin(lat_r)])


def _mask_polygons(mask_data, box):
    """Land cells of a mask grid as merged lon/lat polygons (each cell a box between
    the midpoints of its neighbours)."""
    lon2d, lat2d, mask = mask_data
    half_lon = 0.5 * np.abs(np.gradient(lon2d, axis=1)) if lon2d.shape[1] > 1 else np.full(lon2d.shape, 0.5)
    half_lat = 0.5 * np.abs(np.gradient(lat2d, axis=0)) if lat2d.shape[0] > 1 else np.full(lat2d.shape, 0.5)
    j, i = np.nonzero(mask)
    cells = shapely.box(lon2d[j, i] - half_lon[j, i], lat2d[j, i] - half_lat[j, i],
                        lon2d[j, i] + half_lon[j, i], lat2d[j, i] + half_lat[j, i])
    merged = shapely.clip_by_rect(shapely.union_all(cells), *box)
    return shapely.MultiPolygon(_polygons(merged))
