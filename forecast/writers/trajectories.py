"""particles.nc: particle trajectories as a CF-1.8 discrete sampling geometry.

The orthogonal multidimensional representation of CF appendix H.4.1 with one time
axis shared by all trajectories (as OpenDrift writes it): dimensions
(trajectory, time), ``featureType = "trajectory"``, a ``trajectory`` variable with
``cf_role = "trajectory_id"``, and data variables lon, lat, u, v, mass, thickness,
concentration, smoothing_length, alive. A retired particle keeps its row; its values are _FillValue
from the first time it is retired.
"""
from __future__ import annotations

from pathlib import Path

import netCDF4
import numpy as np

from forecast.writers.attributes import VARIABLES, fill_value
from forecast.writers.base import IterationInterval, PendingRecords, Writer
from forecast.writers.fields import hours_since, time_units

DATA_NAMES = ("lon", "lat", "u", "v", "mass", "thickness", "concentration", "smoothing_length")
TIME_CHUNK = 24  # records per chunk along time: a day of hourly output


class TrajectoryWriter(Writer):
    """Writes particles.nc on its schedule."""

    def __init__(self, path: Path, schedule: IterationInterval, start: np.datetime64, ids: np.ndarray,
                 global_attributes: dict):
        super().__init__(path, schedule)
        self.start = start
        self.ids = np.asarray(ids, np.int64)
        self.global_attributes = global_attributes
        self._nc: netCDF4.Dataset | None = None
        self._pending = PendingRecords()

    def initialise(self, simulation) -> None:
        nc = netCDF4.Dataset(self.path, "w", format="NETCDF4")
        nc.setncatts({**self.global_attributes, "featureType": "trajectory", "cdm_data_type": "Trajectory"})
        n = self.ids.size
        nc.createDimension("trajectory", n)
        nc.createDimension("time", None)
        traj = nc.createVariable("trajectory", "i8", ("trajectory",))
        traj.setncatts({"cf_role": "trajectory_id", "long_name": "particle identifier"})
        traj[:] = self.ids
        time = nc.createVariable("time", "f8", ("time",))
        time.setncatts({"standard_name": "time", "long_name": "time", "units": time_units(self.start),
                        "calendar": "standard", "axis": "T"})
        chunks = (max(1, min(n, 65536)), TIME_CHUNK)
        for name in DATA_NAMES + ("alive",):
            dtype, attrs = VARIABLES[name]
            var = nc.createVariable(name, dtype, ("trajectory", "time"), zlib=True, complevel=4, shuffle=True,
                                    chunksizes=chunks, fill_value=fill_value(dtype))
            extra = {} if name in ("lon", "lat") else {"coordinates": "time lat lon"}
            var.setncatts({**attrs, **extra})
        self._nc = nc

    def resume(self, simulation, records: int) -> None:
        self._nc = netCDF4.Dataset(self.path, "a")
        self.records = records
        self._pending = PendingRecords()

    def write(self, simulation) -> None:
        """Take the snapshot's record: values as float64 with the mask of retired or
        non-finite entries (written as _FillValue), in blocks (writers.base)."""
        snap = simulation.snapshot()
        k = self.records
        dead = ~np.asarray(snap.alive, bool)
        values = {"lon": snap.lon, "lat": snap.lat, "u": snap.u_east, "v": snap.v_north, "mass": snap.mass,
                  "thickness": snap.floe_thickness, "concentration": snap.concentration,
                  "smoothing_length": snap.smoothing_length}
        record = {"time": hours_since(snap.time, self.start), "alive": (~dead).astype(np.int8)}
        for name, array in values.items():
            record[name] = np.array(array, np.float64)
            record[name + ".mask"] = dead | ~np.isfinite(array)
        self.records = k + 1
        if self._pending.add(k, record):
            self._write_pending()

    def _write_pending(self) -> None:
        """Write the records held, one block per variable, columns first .. first + n."""
        first, records = self._pending.take()
        if not records:
            return
        nc = self._nc
        last = first + len(records)
        nc["time"][first:last] = np.array([r["time"] for r in records])
        for name in DATA_NAMES:
            data = np.stack([r[name] for r in records], axis=1)
            mask = np.stack([r[name + ".mask"] for r in records], axis=1)
            nc[name][:, first:last] = np.ma.masked_array(data, mask=mask)
        nc["alive"][:, first:last] = np.stack([r["alive"] for r in records], axis=1)

    def flush(self) -> None:
        if self._nc is not None:
            self._write_pending()
            self._nc.sync()

    def close(self, simulation) -> None:
        if self._nc is not None:
            self.flush()
            self._nc.close()
            self._nc = None
