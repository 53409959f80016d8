"""Writers for the real product layouts the sample inputs use (shared FORMATS.md and the
CONTRACT.md input table), through netCDF4.

- :func:`write_era5_cds`: ERA5 single levels, new CDS netCDF: ``valid_time`` int64
  seconds since 1970, latitude north to south, float32 with NaN fill, scalar
  ``number``, string ``expver``, ``standard_name = "unknown"`` on u10/v10/t2m.
- :func:`write_era5_legacy`: ERA5 legacy netCDF: int16 packed with scale_factor and
  add_offset, ``_FillValue``/``missing_value`` -32767, ``time`` int32 hours since 1900.
- :func:`write_cmems_ice`: Copernicus Marine sea-ice layout, ``siconc``/``sithick``
  on (time, latitude, longitude), NaN over land.
- :func:`write_cmems_currents`: Copernicus Marine currents, ``uo``/``vo`` on (time,
  depth, latitude, longitude) with the top level at 0.494 m.
- :func:`write_tides`: tidal-current harmonic constants on (constituent, lat, lon).

Every writer takes ``attrs`` for the global attributes, where the sample script states
that the values are synthetic and where they come from.
"""
from __future__ import annotations

import os
from pathlib import Path

import netCDF4
import numpy as np

ERA5_VARIABLES = {
    # name: (long_name, units, standard_name written by the CDS converter, GRIB paramId)
    "u10": ("10 metre U wind component", "m s**-1", "unknown", 165),
    "v10": ("10 metre V wind component", "m s**-1", "unknown", 166),
    "t2m": ("2 metre temperature", "K", "unknown", 167),
    "d2m": ("2 metre dewpoint temperature", "K", "unknown", 168),
    "tcc": ("Total cloud cover", "(0 - 1)", "cloud_area_fraction", 164),
    "ssrd": ("Surface short-wave (solar) radiation downwards", "J m**-2",
             "surface_downwelling_shortwave_flux_in_air", 169),
    "strd": ("Surface long-wave (thermal) radiation downwards", "J m**-2", "unknown", 175),
}
ACCUMULATED = ("ssrd", "strd")


def _open(path: Path) -> tuple[netCDF4.Dataset, Path]:
    """Write to a temporary name; :func:`_close` renames it into place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    return netCDF4.Dataset(tmp, "w", format="NETCDF4"), tmp


def _close(ds: netCDF4.Dataset, tmp: Path, path: Path) -> None:
    ds.close()
    os.replace(tmp, path)


def _global(ds, attrs: dict) -> None:
    for key, value in attrs.items():
        ds.setncattr(key, value)


def write_era5_cds(path, times: np.ndarray, lat: np.ndarray, lon: np.ndarray, fields: dict, attrs: dict) -> None:
    """times: datetime64[s] (nt,); lat decreasing (ny,); lon (nx,); fields name -> (nt, ny, nx)."""
    assert np.all(np.diff(lat) < 0), "new-CDS latitude runs north to south"
    ds, tmp = _open(path)
    ds.createDimension("valid_time", len(times))
    ds.createDimension("latitude", len(lat))
    ds.createDimension("longitude", len(lon))
    number = ds.createVariable("number", "i8")
    number.long_name = "ensemble member numerical id"
    number.units = "1"
    number.standard_name = "realization"
    number.assignValue(0)
    vt = ds.createVariable("valid_time", "i8", ("valid_time",))
    vt.long_name = "time"
    vt.standard_name = "time"
    vt.units = "seconds since 1970-01-01"
    vt.calendar = "proleptic_gregorian"
    vt[:] = times.astype("datetime64[s]").astype(np.int64)
    la = ds.createVariable("latitude", "f8", ("latitude",))
    la.units, la.standard_name, la.long_name, la.stored_direction = "degrees_north", "latitude", "latitude", "decreasing"
    la[:] = lat
    lo = ds.createVariable("longitude", "f8", ("longitude",))
    lo.units, lo.standard_name, lo.long_name = "degrees_east", "longitude", "longitude"
    lo[:] = lon
    ex = ds.createVariable("expver", str, ("valid_time",))
    ex.long_name = "experiment version"
    ex[:] = np.array(["0001"] * len(times), dtype=object)
    for name, values in fields.items():
        long_name, units, standard_name, param = ERA5_VARIABLES[name]
        var = ds.createVariable(name, "f4", ("valid_time", "latitude", "longitude"), fill_value=np.float32(np.nan),
                                zlib=True, complevel=4)
        var.GRIB_paramId = np.int64(param)
        var.GRIB_stepType = "accum" if name in ACCUMULATED else "instant"
        var.long_name, var.units, var.standard_name = long_name, units, standard_name
        var.coordinates = "number valid_time latitude longitude expver"
        var[:] = values.astype(np.float32)
    _global(ds, {"GRIB_centre": "ecmf", "GRIB_centreDescription": "European Centre for Medium-Range Weather Forecasts",
                 "Conventions": "CF-1.7", "institution": "European Centre for Medium-Range Weather Forecasts", **attrs})
    _close(ds, tmp, Path(path))


def _pack(values: np.ndarray) -> tuple[np.ndarray, float, float]:
    """ERA5 legacy packing: add_offset mid-range, scale over 2**16 - 4 steps, so that the
    packed values span -32766 .. 32766 and the minimum never packs to the fill value
    -32767 (over 2**16 - 2 steps it did: every zero of the night-time shortwave read
    back as missing)."""
    vmin, vmax = float(np.nanmin(values)), float(np.nanmax(values))
    scale = (vmax - vmin) / (2**16 - 4) if vmax > vmin else 1.0
    offset = 0.5 * (vmax + vmin)
    packed = np.round((values - offset) / scale)
    packed = np.where(np.isfinite(packed), packed, -32767).astype(np.int16)
    return packed, scale, offset


def write_era5_legacy(path, times: np.ndarray, lat: np.ndarray, lon: np.ndarray, fields: dict, attrs: dict) -> None:
    """The legacy layout: int16 packed fields on (time, latitude, longitude)."""
    ds, tmp = _open(path)
    ds.set_auto_maskandscale(False)
    ds.createDimension("longitude", len(lon))
    ds.createDimension("latitude", len(lat))
    ds.createDimension("time", len(times))
    lo = ds.createVariable("longitude", "f4", ("longitude",))
    lo.units, lo.long_name = "degrees_east", "longitude"
    lo[:] = lon.astype(np.float32)
    la = ds.createVariable("latitude", "f4", ("latitude",))
    la.units, la.long_name = "degrees_north", "latitude"
    la[:] = lat.astype(np.float32)
    ti = ds.createVariable("time", "i4", ("time",))
    ti.units, ti.long_name, ti.calendar = "hours since 1900-01-01 00:00:00.0", "time", "gregorian"
    hours = (times.astype("datetime64[h]") - np.datetime64("1900-01-01T00", "h")).astype(np.int64)
    ti[:] = hours.astype(np.int32)
    for name, values in fields.items():
        long_name, units, standard_name, _ = ERA5_VARIABLES[name]
        packed, scale, offset = _pack(values.astype(np.float64))
        var = ds.createVariable(name, "i2", ("time", "latitude", "longitude"), fill_value=np.int16(-32767))
        var.set_auto_maskandscale(False)
        var.scale_factor = np.float64(scale)
        var.add_offset = np.float64(offset)
        var.missing_value = np.int16(-32767)
        var.units, var.long_name = units, long_name
        if standard_name != "unknown":
            var.standard_name = standard_name
        var[:] = packed
    _global(ds, {"Conventions": "CF-1.6", **attrs})
    _close(ds, tmp, Path(path))


def write_cmems_ice(path, time: np.datetime64, lat: np.ndarray, lon: np.ndarray, concentration: np.ndarray,
                    thickness: np.ndarray, attrs: dict, coordinate_type: str = "f8") -> None:
    """siconc (1) and sithick (m) on (time=1, latitude, longitude); NaN marks land.
    coordinate_type: "f8" (recent ARCO products) or "f4" (older files)."""
    ds, tmp = _open(path)
    ds.createDimension("time", 1)
    ds.createDimension("latitude", len(lat))
    ds.createDimension("longitude", len(lon))
    ti = ds.createVariable("time", "f8", ("time",))
    ti.units, ti.calendar, ti.standard_name, ti.axis = "hours since 1950-01-01", "standard", "time", "T"
    ti[:] = (np.datetime64(time, "s") - np.datetime64("1950-01-01T00:00:00", "s")).astype(np.int64) / 3600.0
    la = ds.createVariable("latitude", coordinate_type, ("latitude",))
    la.units, la.standard_name, la.long_name, la.axis = "degrees_north", "latitude", "Latitude", "Y"
    la[:] = lat
    lo = ds.createVariable("longitude", coordinate_type, ("longitude",))
    lo.units, lo.standard_name, lo.long_name, lo.axis = "degrees_east", "longitude", "Longitude", "X"
    lo[:] = lon
    for name, standard_name, units, long_name, values in (
            ("siconc", "sea_ice_area_fraction", "1", "Sea ice area fraction", concentration),
            ("sithick", "sea_ice_thickness", "m", "Sea ice thickness", thickness)):
        var = ds.createVariable(name, "f4", ("time", "latitude", "longitude"), fill_value=np.float32(np.nan),
                                zlib=True, complevel=4)
        var.standard_name, var.units, var.long_name = standard_name, units, long_name
        var.cell_methods = "area: mean where sea"
        var[0] = values.astype(np.float32)
    _global(ds, {"Conventions": "CF-1.8", "product_type": "sea ice analysis (CMEMS layout)", **attrs})
    _close(ds, tmp, Path(path))


def write_cmems_currents(path, times: np.ndarray, lat: np.ndarray, lon: np.ndarray, u: np.ndarray, v: np.ndarray,
                         attrs: dict) -> None:
    """uo/vo (m s-1) on (time, depth=1, latitude, longitude), top level 0.494 m; NaN over land."""
    ds, tmp = _open(path)
    ds.createDimension("time", len(times))
    ds.createDimension("depth", 1)
    ds.createDimension("latitude", len(lat))
    ds.createDimension("longitude", len(lon))
    ti = ds.createVariable("time", "f8", ("time",))
    ti.units, ti.calendar, ti.standard_name, ti.axis = "seconds since 1970-01-01 00:00:00", "gregorian", "time", "T"
    ti[:] = times.astype("datetime64[s]").astype(np.int64).astype(np.float64)
    de = ds.createVariable("depth", "f4", ("depth",))
    de.units, de.standard_name, de.positive, de.axis = "m", "depth", "down", "Z"
    de[:] = np.array([0.494025], np.float32)
    la = ds.createVariable("latitude", "f4", ("latitude",))
    la.units, la.standard_name, la.axis = "degrees_north", "latitude", "Y"
    la[:] = lat.astype(np.float32)
    lo = ds.createVariable("longitude", "f4", ("longitude",))
    lo.units, lo.standard_name, lo.axis = "degrees_east", "longitude", "X"
    lo[:] = lon.astype(np.float32)
    for name, standard_name, values in (("uo", "eastward_sea_water_velocity", u),
                                        ("vo", "northward_sea_water_velocity", v)):
        var = ds.createVariable(name, "f4", ("time", "depth", "latitude", "longitude"),
                                fill_value=np.float32(np.nan), zlib=True, complevel=4)
        var.standard_name, var.units = standard_name, "m s-1"
        var[:, 0] = values.astype(np.float32)
    _global(ds, {"Conventions": "CF-1.8", **attrs})
    _close(ds, tmp, Path(path))


def write_tides(path, constituents: list[str], lat: np.ndarray, lon: np.ndarray, u_amplitude, u_phase,
                v_amplitude, v_phase, attrs: dict) -> None:
    """Harmonic constants (constituent, lat, lon): amplitudes m/s, phases degrees
    (Greenwich phase lag); NaN over land."""
    ds, tmp = _open(path)
    ds.createDimension("constituent", len(constituents))
    ds.createDimension("lat", len(lat))
    ds.createDimension("lon", len(lon))
    co = ds.createVariable("constituent", str, ("constituent",))
    co.long_name = "tidal constituent (lower-case Doodson name)"
    co[:] = np.array([c.lower() for c in constituents], dtype=object)
    la = ds.createVariable("lat", "f8", ("lat",))
    la.units, la.standard_name = "degrees_north", "latitude"
    la[:] = lat
    lo = ds.createVariable("lon", "f8", ("lon",))
    lo.units, lo.standard_name = "degrees_east", "longitude"
    lo[:] = lon
    for name, units, long_name, values in (
            ("u_amplitude", "m s-1", "eastward tidal current amplitude", u_amplitude),
            ("u_phase", "degrees", "eastward tidal current Greenwich phase lag", u_phase),
            ("v_amplitude", "m s-1", "northward tidal current amplitude", v_amplitude),
            ("v_phase", "degrees", "northward tidal current Greenwich phase lag", v_phase)):
        var = ds.createVariable(name, "f4", ("constituent", "lat", "lon"), fill_value=np.float32(np.nan))
        var.units, var.long_name = units, long_name
        var[:] = np.asarray(values, np.float32)
    _global(ds, {"Conventions": "CF-1.8", "phase_convention": "Greenwich phase lag (degrees), "
                 "current = A cos(omega t + V0 + u - g) with nodal corrections", **attrs})
    _close(ds, tmp, Path(path))
