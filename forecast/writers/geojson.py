"""particles.geojson and ice_edge.geojson (RFC 7946), exported from the NetCDF products.

Both are made once the NetCDF files are closed, from those files, so that they hold
exactly what fields.nc and particles.nc hold (and a restarted run needs no extra state):

- particles.geojson: one LineString of [lon, lat] positions per particle over the
  times it was active, with the particle's values at its last active time;
- ice_edge.geojson: one feature per output time, the region where siconc >= 0.15 as
  a MultiPolygon (contours of the gridded concentration, by contourpy), clipped to
  the water geometry and the scene box. Exterior rings run counter-clockwise and
  holes clockwise (RFC 7946 section 3.1.6); every ring is closed.

Positions are written to :data:`COORDINATE_DECIMALS` decimals of a degree (RFC 7946
section 11.2), and a particle's float32 values (u, v, thickness, concentration) with the
shortest digits that give back the float32 of particles.nc: the 15-17 significant digits
of a float64 made the seed case's particles.geojson 1.6 times the size.
"""
from __future__ import annotations

import functools
import json
from pathlib import Path

import contourpy
import netCDF4
import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon, box, mapping
from pyproj import Transformer
from shapely.geometry.polygon import orient

ICE_EDGE_CONCENTRATION = 0.15  # the conventional ice-edge threshold (shared PHYSICS.md section 8), 1
# decimals of a degree in the GeoJSON positions: 1e-6 degree is 0.11 m of latitude (RFC 7946
# section 11.2's example), far below the forecast's position error and the output grid's cells
COORDINATE_DECIMALS = 6


def iso_time(nc_time, index: int) -> str:
    """ISO 8601 UTC text of one record of a CF time variable."""
    value = netCDF4.num2date(nc_time[index], nc_time.units, nc_time.calendar,
                             only_use_cftime_datetimes=False, only_use_python_datetimes=True)
    return value.strftime("%Y-%m-%dT%H:%M:%SZ")


def iso_times(nc_time) -> list[str]:
    """:func:`iso_time` of every record, from one read and one decoding of the variable
    (the per-record form costs a netCDF read and a decoding each)."""
    values = netCDF4.num2date(nc_time[:], nc_time.units, nc_time.calendar,
                              only_use_cftime_datetimes=False, only_use_python_datetimes=True)
    return [value.strftime("%Y-%m-%dT%H:%M:%SZ") for value in np.atleast_1d(values)]


def _write_json(data: dict, path: Path) -> None:
    text = json.dumps(data, separators=(",", ":"), allow_nan=False)
    Path(path).write_text(text + "\n", encoding="utf-8")


def export_particles(particles_nc: Path, path: Path) -> int:
    """Write particles.geojson from particles.nc; returns the number of features.

    The features are encoded and written one at a time, so memory holds one feature's
    objects, not the whole collection's: for the Bohai storm's 54,701 trajectories of 33
    positions the one-document form peaked at 810 MB above the process's baseline
    (docs/bench/bohai-96h.md, "Peak memory"). The bytes are those of one ``json.dumps`` of
    the whole collection with the same separators (the encoding is compositional)."""
    encoder = json.JSONEncoder(separators=(",", ":"), allow_nan=False)
    with netCDF4.Dataset(particles_nc) as nc:
        lon = np.round(np.ma.filled(nc["lon"][:].astype(float), np.nan), COORDINATE_DECIMALS)
        lat = np.round(np.ma.filled(nc["lat"][:].astype(float), np.nan), COORDINATE_DECIMALS)
        valid = np.isfinite(lon) & np.isfinite(lat)
        # each particle's last active record (0 where it has none: such particles are skipped)
        last_index = valid.shape[1] - 1 - np.argmax(valid[:, ::-1], axis=1) if valid.size else np.zeros(0, int)
        rows = np.arange(valid.shape[0])
        ids = np.asarray(nc["trajectory"][:])
        # only the values at the last active record are kept, one variable read at a time,
        # in the variable's own type (float32 values are written with a float32's digits)
        final = {name: np.ma.filled(nc[name][:], np.nan)[rows, last_index]
                 for name in ("u", "v", "mass", "thickness", "concentration")}
        active_at_end = np.ma.filled(nc["alive"][:, -1], 0) == 1
        times = iso_times(nc["time"])
    count = 0
    with open(path, "w", encoding="utf-8") as out:
        out.write('{"type":"FeatureCollection","features":[')
        for k in range(ids.size):
            index = np.flatnonzero(valid[k])
            if index.size == 0:
                continue
            coords = np.column_stack([lon[k, index], lat[k, index]]).tolist()
            if len(coords) == 1:
                coords.append(list(coords[0]))  # RFC 7946 LineString: two or more positions
            last = int(last_index[k])
            props = {"id": int(ids[k]), "time": times[last], "active": bool(active_at_end[k])}
            for key, name in (("u_east_m_s", "u"), ("v_north_m_s", "v"), ("mass_kg", "mass"),
                              ("thickness_m", "thickness"), ("concentration", "concentration")):
                value = final[name][k]
                props[key] = float(str(value)) if np.isfinite(value) else None
            if count:
                out.write(",")
            out.write(encoder.encode({"type": "Feature", "id": int(ids[k]),
                                      "geometry": {"type": "LineString", "coordinates": coords},
                                      "properties": props}))
            count += 1
        out.write("]}\n")
    return count


def _polygons(points_list, offsets_list) -> list[Polygon]:
    out = []
    for points, offsets in zip(points_list, offsets_list):
        rings = [points[offsets[i]:offsets[i + 1]] for i in range(len(offsets) - 1)]
        rings = [r for r in rings if len(r) >= 3]
        if not rings:
            continue
        poly = Polygon(rings[0], rings[1:])
        if not poly.is_valid:
            poly = shapely.make_valid(poly)
        out.append(poly)
    return out


def _as_multipolygon(geometry) -> MultiPolygon:
    parts = []
    for geom in getattr(geometry, "geoms", [geometry]):
        if isinstance(geom, Polygon) and not geom.is_empty and geom.area > 0:
            parts.append(orient(geom, sign=1.0))
        elif hasattr(geom, "geoms"):
            parts.extend(_as_multipolygon(geom).geoms)
    return MultiPolygon(parts)


def ice_edge_geometry(lon, lat, concentration, clip) -> MultiPolygon:
    """The siconc >= 0.15 region of one gridded field as an oriented MultiPolygon in lon/lat,
    its vertices on the 10^-COORDINATE_DECIMALS degree grid (shapely.set_precision keeps
    the geometry valid while it snaps)."""
    conc = np.ma.filled(np.ma.masked_invalid(np.ma.asarray(concentration, float)), 0.0)
    if lon.size < 2 or lat.size < 2 or not np.any(conc >= ICE_EDGE_CONCENTRATION):
        return MultiPolygon()
    gen = contourpy.contour_generator(x=lon, y=lat, z=conc, fill_type=contourpy.FillType.OuterOffset)
    points, offsets = gen.filled(ICE_EDGE_CONCENTRATION, np.inf)
    region = shapely.union_all(_polygons(points, offsets))
    return _as_multipolygon(shapely.set_precision(region.intersection(clip), 10.0 ** -COORDINATE_DECIMALS))


@functools.lru_cache(maxsize=8)
def _equal_area(lon0: float, lat0: float) -> Transformer:
    """lon/lat -> Lambert azimuthal equal-area about (lon0, lat0), built once per centre
    (pyproj builds a transformer in about 10 ms; an export asks for one per output time)."""
    return Transformer.from_crs("EPSG:4326", f"+proj=laea +lat_0={lat0} +lon_0={lon0} +datum=WGS84",
                                always_xy=True)


def polygon_area_km2(geometry, bbox) -> float:
    """Area (km2) of a lon/lat geometry in a Lambert azimuthal equal-area projection about the box centre."""
    if geometry.is_empty:
        return 0.0
    transformer = _equal_area(0.5 * (bbox[0] + bbox[2]), 0.5 * (bbox[1] + bbox[3]))
    return float(shapely.transform(geometry, lambda xy: np.column_stack(transformer.transform(xy[:, 0], xy[:, 1])))
                 .area) / 1e6


def export_ice_edge(fields_nc: Path, path: Path, water_geometry, bbox) -> list[float]:
    """Write ice_edge.geojson from fields.nc; returns the area (km2) inside the ice edge per time.

    ``water_geometry`` is a shapely geometry in lon/lat (None: all water)."""
    clip = box(*bbox) if water_geometry is None else water_geometry.intersection(box(*bbox))
    features, areas = [], []
    with netCDF4.Dataset(fields_nc) as nc:
        lon = np.asarray(nc["lon"][:], float)
        lat = np.asarray(nc["lat"][:], float)
        times = iso_times(nc["time"])
        siconc = nc["siconc"][:]             # one read (a read per time costs about 0.7 ms)
    for k in range(len(times)):
        geom = ice_edge_geometry(lon, lat, siconc[k], clip)
        extent_km2 = polygon_area_km2(geom, bbox)
        areas.append(extent_km2)
        features.append({"type": "Feature", "geometry": mapping(geom) if not geom.is_empty
                         else {"type": "MultiPolygon", "coordinates": []},
                         "properties": {"time": times[k], "concentration_threshold":
                                        ICE_EDGE_CONCENTRATION, "ice_extent_km2": round(extent_km2, 6)}})
    _write_json({"type": "FeatureCollection", "bbox": [float(b) for b in bbox], "features": features}, path)
    return areas
