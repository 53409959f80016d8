"""fields.nc: the particles interpolated onto a regular lat-lon grid (CF-1.8, ACDD-1.3).

Variables siconc, sithick, sivol, siu, siv on (time, lat, lon), zlib level 4, chunked one
time slice per chunk (the access pattern of maps and of the ice-edge product). The SPH
interpolation is in :mod:`forecast.writers.sph_interpolation`; the relative volume
error of each written time is the variable ``ice_volume_error`` (and ``volume_errors``).
"""
from __future__ import annotations

from pathlib import Path

import netCDF4
import numpy as np

from forecast.writers.attributes import VARIABLES, fill_value
from forecast.writers.base import IterationInterval, PendingRecords, Writer
from forecast.writers.sph_interpolation import OutputGrid, grid_particles

FIELD_NAMES = ("siconc", "sithick", "sivol", "siu", "siv")


def time_units(start: np.datetime64) -> str:
    text = str(np.datetime64(start, "s")).replace("T", " ")
    return f"hours since {text}"


def hours_since(time: np.datetime64, start: np.datetime64) -> float:
    return float((np.datetime64(time, "ms") - np.datetime64(start, "ms")) / np.timedelta64(1, "ms")) / 3.6e6


class FieldsWriter(Writer):
    """Writes fields.nc on its schedule."""

    def __init__(self, path: Path, schedule: IterationInterval, grid: OutputGrid, start: np.datetime64,
                 ice_density: float, kernel: str, global_attributes: dict):
        super().__init__(path, schedule)
        self.grid = grid
        self.start = start
        self.ice_density = ice_density
        self.kernel = kernel
        self.global_attributes = global_attributes
        self.volume_errors: list[float] = []
        self._nc: netCDF4.Dataset | None = None
        self._pending = PendingRecords()

    def initialise(self, simulation) -> None:
        nc = netCDF4.Dataset(self.path, "w", format="NETCDF4")
        nc.setncatts({**self.global_attributes, "cdm_data_type": "Grid"})
        nc.createDimension("time", None)
        nc.createDimension("lat", self.grid.lat.size)
        nc.createDimension("lon", self.grid.lon.size)
        time = nc.createVariable("time", "f8", ("time",))
        time.setncatts({"standard_name": "time", "long_name": "time", "units": time_units(self.start),
                        "calendar": "standard", "axis": "T"})
        lat = nc.createVariable("lat", "f8", ("lat",))
        lat.setncatts({"standard_name": "latitude", "long_name": "latitude", "units": "degrees_north", "axis": "Y"})
        lat[:] = self.grid.lat
        lon = nc.createVariable("lon", "f8", ("lon",))
        lon.setncatts({"standard_name": "longitude", "long_name": "longitude", "units": "degrees_east", "axis": "X"})
        lon[:] = self.grid.lon
        crs = nc.createVariable("crs", "i4")
        crs.setncatts({"grid_mapping_name": "latitude_longitude", "semi_major_axis": 6378137.0,
                       "inverse_flattening": 298.257223563})
        area = nc.createVariable("cell_area", "f8", ("lat", "lon"), zlib=True, complevel=4)
        area.setncatts({"standard_name": "cell_area", "units": "m2", "long_name": "area of the grid cell"})
        area[:] = np.repeat(self.grid.cell_area[:, None], self.grid.lon.size, axis=1)
        mask = nc.createVariable("water", "i1", ("lat", "lon"), zlib=True, complevel=4)
        mask.setncatts({"long_name": "cell centre is water (1) or land (0)", "units": "1",
                        "flag_values": np.array([0, 1], np.int8), "flag_meanings": "land water"})
        mask[:] = self.grid.water.astype(np.int8)
        err = nc.createVariable("ice_volume_error", "f8", ("time",))
        err.setncatts({"long_name": "relative difference of gridded and particle ice volume", "units": "1"})
        chunks = (1, self.grid.lat.size, self.grid.lon.size)
        for name in FIELD_NAMES:
            dtype, attrs = VARIABLES[name]
            var = nc.createVariable(name, dtype, ("time", "lat", "lon"), zlib=True, complevel=4,
                                    shuffle=True, chunksizes=chunks, fill_value=fill_value(dtype))
            var.setncatts({**attrs, "grid_mapping": "crs", "coordinates": "lat lon",
                           "cell_measures": "area: cell_area"})
        self._nc = nc

    def resume(self, simulation, records: int) -> None:
        self._nc = netCDF4.Dataset(self.path, "a")
        self.records = records
        self.volume_errors = [float(v) for v in self._nc["ice_volume_error"][:records]]
        self._pending = PendingRecords()

    def write(self, simulation) -> None:
        """Grid the snapshot and take the record (NaN and land cells masked, written as
        _FillValue), in blocks (writers.base)."""
        snap = simulation.snapshot()
        gridded = grid_particles(self.grid, snap.lon, snap.lat, snap.x, snap.y, snap.smoothing_length, snap.mass,
                                 snap.floe_thickness, snap.u_east, snap.v_north, snap.alive, self.ice_density,
                                 self.kernel)
        values = {"siconc": gridded.concentration, "sithick": gridded.floe_thickness,
                  "sivol": gridded.mean_thickness, "siu": gridded.u_east, "siv": gridded.v_north}
        k = self.records
        land = ~self.grid.water
        record = {"time": hours_since(snap.time, self.start), "ice_volume_error": gridded.volume_error}
        for name, field in values.items():
            data = np.ma.masked_invalid(np.asarray(field, np.float64))
            data[land] = np.ma.masked
            record[name] = data
        self.volume_errors.append(gridded.volume_error)
        self.records = k + 1
        if self._pending.add(k, record):
            self._write_pending()

    def _write_pending(self) -> None:
        """Write the records held, one block per variable, times first .. first + n."""
        first, records = self._pending.take()
        if not records:
            return
        nc = self._nc
        last = first + len(records)
        nc["time"][first:last] = np.array([r["time"] for r in records])
        for name in FIELD_NAMES:
            nc[name][first:last, :, :] = np.ma.stack([r[name] for r in records])
        nc["ice_volume_error"][first:last] = np.array([r["ice_volume_error"] for r in records])

    def flush(self) -> None:
        if self._nc is not None:
            self._write_pending()
            self._nc.sync()

    def close(self, simulation) -> None:
        if self._nc is not None:
            self.flush()
            self._nc.close()
            self._nc = None
