"""report.html figures: drawn without library warnings reaching the command line."""
from __future__ import annotations

import warnings

import netCDF4
import numpy as np

from forecast.report.figures import draw_map

BBOX = (121.0, 40.0, 121.03, 40.02)


def _write_products(tmp_path):
    """fields.nc and particles.nc of a run whose only particle left the box before the end."""
    fields = tmp_path / "fields.nc"
    with netCDF4.Dataset(fields, "w") as nc:
        nc.createDimension("time", 2)
        nc.createDimension("lat", 2)
        nc.createDimension("lon", 3)
        nc.createVariable("lon", "f8", ("lon",))[:] = [121.005, 121.015, 121.025]
        nc.createVariable("lat", "f8", ("lat",))[:] = [40.005, 40.015]
        nc.createVariable("siconc", "f4", ("time", "lat", "lon"))[:] = np.zeros((2, 2, 3))
    particles = tmp_path / "particles.nc"
    with netCDF4.Dataset(particles, "w") as nc:
        nc.createDimension("trajectory", 1)
        nc.createDimension("time", 2)
        for name, first in (("lon", 121.01), ("lat", 40.01), ("u", 0.2), ("v", 0.0)):
            var = nc.createVariable(name, "f8", ("trajectory", "time"), fill_value=9.969209968386869e36)
            var[0, 0] = first          # the end time stays fill: the particle was retired
    return fields, particles


def test_map_of_a_run_with_no_ice_at_the_end_draws_without_a_legend_warning(tmp_path):
    """No ice edge and no particle at the end: nothing is labelled, and matplotlib's "No
    artists with labels found to put in legend" went to the user's terminal."""
    fields, particles = _write_products(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        draw_map(tmp_path / "map.png", fields, particles, {"features": []}, None, BBOX, [], "no ice left")
    assert (tmp_path / "map.png").stat().st_size > 0
