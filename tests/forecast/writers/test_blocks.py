"""Streaming writers hold records and write them in blocks (forecast.writers.base):
the files hold every record as written one by one, after flush() and after close()."""
from __future__ import annotations

import shutil

import netCDF4
import numpy as np
import pytest

from forecast.writers import base
from forecast.writers.base import IterationInterval, Snapshot
from forecast.writers.trajectories import TrajectoryWriter

START = np.datetime64("1999-02-08T06:00:00", "ms")
N = 5


def _snapshot(k: int) -> Snapshot:
    alive = np.arange(N) < N - (k // 10)          # one particle retires every 10 records
    values = 100.0 * k + np.arange(N, dtype=float)
    lon = 121.0 + 1e-3 * values
    lon[1] = np.nan if k == 7 else lon[1]          # a non-finite value is written as fill
    return Snapshot(time=START + np.timedelta64(3600 * 1000 * k, "ms"), iteration=60 * k, lon=lon,
                    lat=40.0 + 1e-3 * values, x=values, y=values, u_east=0.01 * values, v_north=-0.01 * values,
                    mass=1e6 + values, floe_thickness=0.2 + 1e-4 * values, concentration=np.full(N, 0.9),
                    smoothing_length=np.full(N, 1500.0), alive=alive)


class _Simulation:
    def __init__(self):
        self.k = 0

    def snapshot(self):
        return _snapshot(self.k)


def _check(path, records: int):
    with netCDF4.Dataset(path) as nc:
        assert nc["time"].shape[0] == records
        np.testing.assert_array_equal(nc["time"][:], np.arange(records, dtype=float))
        lon = nc["lon"][:]
        mass = nc["mass"][:]
        alive = nc["alive"][:]
        for k in range(records):
            snap = _snapshot(k)
            expected = np.ma.masked_array(snap.lon, mask=~snap.alive | ~np.isfinite(snap.lon))
            np.testing.assert_array_equal(np.ma.getmaskarray(lon[:, k]), np.ma.getmaskarray(expected))
            np.testing.assert_array_equal(lon[:, k].compressed(), expected.compressed())
            np.testing.assert_array_equal(mass[:, k].compressed(), snap.mass[snap.alive])
            np.testing.assert_array_equal(alive[:, k], snap.alive.astype(np.int8))


@pytest.mark.parametrize("block_bytes", [base.BLOCK_BYTES, 1])
def test_trajectories_in_blocks_hold_every_record(tmp_path, monkeypatch, block_bytes):
    monkeypatch.setattr(base, "BLOCK_BYTES", block_bytes)   # 1 byte: a block per record
    simulation = _Simulation()
    writer = TrajectoryWriter(tmp_path / "particles.nc", IterationInterval(60), START, np.arange(N), {})
    writer.initialise(simulation)
    for k in range(base.BLOCK_RECORDS + 7):
        simulation.k = k
        writer.write(simulation)
        if k == 10:
            writer.flush()                                 # what a checkpoint copies
            shutil.copy2(writer.path, tmp_path / "copy.nc")
    writer.close(simulation)
    _check(tmp_path / "copy.nc", 11)
    _check(tmp_path / "particles.nc", base.BLOCK_RECORDS + 7)
