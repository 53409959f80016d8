"""Input readers: each wraps one file behind the small interface in ``base``.

``open_reader`` detects the product layout (ERA5 new CDS or legacy, CMEMS currents or
ice, OSI SAF, plain lat/lon, tidal harmonic constants), opens the file lazily, crops it
to the box (plus a margin) and the time window before reading any data, and keeps only
the variables asked for.
"""
from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import xarray as xr

from forecast.errors import InputError
from forecast.readers.base import ConstantReader, Coverage, Reader
from forecast.readers.geometry import GridGeometry, grid_geometry
from forecast.readers.gridded import GriddedReader
from forecast.readers.group import ReaderGroup, extract_netcdf_members
from forecast.readers.ice import IceGrid, IceReader
from forecast.readers.layouts import detect_layout, status_flag_name, tides_included
from forecast.readers.names import ROLES, VARIABLES, variables_for_role
from forecast.readers.tidal import DEFAULT_MIN_AMPLITUDE, TidalReader
from forecast.readers.timeaxis import TimeAxis, find_time_name
from forecast.readers.variables import describe_found, find_variable, variable_source

__all__ = ["open_reader", "Reader", "Coverage", "ConstantReader", "GriddedReader", "IceReader", "IceGrid",
           "TidalReader", "ReaderGroup", "GridGeometry", "VARIABLES", "ROLES"]


def open_dataset(path) -> xr.Dataset:
    """Open a NetCDF file lazily with packing decoded and times left raw; a missing,
    truncated or corrupt file is an InputError naming it. No pandas indexes are built for
    the coordinates (the readers select by position, never by label; building them
    reads every coordinate and costs about 0.1 s of a run's first files)."""
    path = Path(path)
    if not path.exists():
        raise InputError(str(path), "file not found")
    try:
        return xr.open_dataset(path, engine="netcdf4", decode_times=False, decode_timedelta=False,
                               mask_and_scale=True, cache=False, create_default_indexes=False)
    except (OSError, ValueError, RuntimeError, KeyError) as exc:
        raise InputError(str(path), f"not a readable NetCDF file (truncated or corrupt?): {exc}") from None


def open_reader(path, role: str, bbox: tuple[float, float, float, float] | None = None,
                time_window: tuple[np.datetime64, np.datetime64] | None = None,
                variables: list[str] | None = None, margin_deg: float = 0.5,
                required: list[str] | None = None, mapping: dict[str, str] | None = None,
                min_tide_amplitude: float = DEFAULT_MIN_AMPLITUDE) -> Reader:
    """Open one input file as a reader.

    path: NetCDF file, or a zip of NetCDF files (the CDS delivery of ERA5: one file per
    step type), read as one; role: "ice", "atmosphere", "ocean" or "tides";
    bbox: (lon_min, lat_min, lon_max, lat_max) degrees, cropped with ``margin_deg``
    (degrees, default 0.5) plus one grid node; time_window: (start, end) kept with the
    slices that bracket it; variables: standard names to read (default: all the role
    knows) - those absent from the file are simply not served, unless listed in
    ``required``, which raises InputError listing what the file holds;
    mapping: standard name -> variable name, for files without standard names;
    min_tide_amplitude: m/s, tidal constituents below it are dropped (tides only).
    """
    if role not in ROLES:
        raise ValueError(f"unknown reader role '{role}', expected one of {ROLES}")
    path = str(path)
    if Path(path).is_file() and zipfile.is_zipfile(path):
        return _open_zip(path, role, bbox, time_window, variables, margin_deg, required, mapping,
                         min_tide_amplitude)
    return _open_file(path, role, bbox, time_window, variables, margin_deg, required, mapping, min_tide_amplitude)


def _open_zip(path, role, bbox, time_window, variables, margin_deg, required, mapping, min_tide_amplitude):
    """A zip of NetCDF files (the CDS delivery of ERA5) as one ReaderGroup."""
    folder, members = extract_netcdf_members(path)
    readers = []
    try:
        for member in members:
            readers.append(_open_file(str(member), role, bbox, time_window, variables, margin_deg, None, mapping,
                                      min_tide_amplitude))
        group = ReaderGroup(path, readers, folder)
    except BaseException:
        for reader in readers:                    # nothing of a refused archive is left open or unpacked
            reader.close()
        folder.cleanup()
        raise
    missing = [n for n in (required or []) if n not in group.variables]
    if missing:
        found = "; ".join(f"{Path(r.path).name}: {describe_found(r._ds)}" for r in readers if hasattr(r, "_ds"))
        group.close()
        raise InputError(path, f"missing required variable {missing[0]} (names "
                         f"{', '.join(VARIABLES[missing[0]].product_names)}); found: {found}", variable=missing[0])
    return group


def _open_file(path, role, bbox, time_window, variables, margin_deg, required, mapping, min_tide_amplitude):
    ds = open_dataset(path)
    try:
        return _reader_for(ds, path, role, bbox, time_window, variables, margin_deg, required, mapping,
                           min_tide_amplitude)
    except BaseException:
        ds.close()                                # a refused file is not left open
        raise


def _reader_for(ds, path, role, bbox, time_window, variables, margin_deg, required, mapping, min_tide_amplitude):
    geometry = grid_geometry(ds, path, bbox, margin_deg, require_box=role != "ice")
    if role == "tides":
        with ds:                                  # the constants are read at once
            return TidalReader(path, ds, geometry, min_tide_amplitude)
    wanted = list(variables) if variables is not None else list(variables_for_role(role))
    for name in list(wanted) + list(required or []):
        if name not in VARIABLES:
            raise ValueError(f"unknown variable '{name}', expected one of {sorted(VARIABLES)}")
    layout = detect_layout(ds)
    time_name = find_time_name(ds)
    time_axis = TimeAxis.from_dataset(path, ds, time_name, time_window) if time_name else None
    sources = {}
    for name in dict.fromkeys(wanted + list(required or [])):
        var_name = find_variable(ds, name, mapping)
        if var_name is not None:
            sources[name] = variable_source(path, ds, name, var_name, geometry.dims, time_name)
    missing = [n for n in (required or []) if n not in sources]
    if missing:
        spec = VARIABLES[missing[0]]
        if mapping and missing[0] in mapping:
            raise InputError(path, f"the scene's variable table gives '{mapping[missing[0]]}' for {missing[0]}, and "
                             f"the file has no variable of that name; found: {describe_found(ds)}",
                             variable=mapping[missing[0]])
        raise InputError(path, f"missing required variable {missing[0]} (standard_name {spec.standard_name} "
                         f"or names {', '.join(spec.product_names)}); found: {describe_found(ds)}",
                         variable=missing[0])
    flag_name = status_flag_name(ds) if layout == "osisaf" else None
    cls = IceReader if role == "ice" else GriddedReader
    reader = cls(path, ds, role, layout, geometry, time_axis, sources, flag_name)
    if role == "ocean":
        reader.tides_included = tides_included(ds)
    return reader
