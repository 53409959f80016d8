"""forecast.report.pairing: the share of particles closed up on a neighbour, from positions and
from a run's particles.nc, and the run's warning."""
from __future__ import annotations

import json

import netCDF4
import numpy as np
import pytest

from forecast.projection import LocalProjection
from forecast.report.pairing import PAIR_FRACTION, WARN_SHARE, paired_share, pairing_record, pairing_warning

SPACING = 1000.0


def _lattice(n_side=10):
    x, y = np.meshgrid(np.arange(n_side) * SPACING, np.arange(n_side) * SPACING)
    # l a little above the spacing, as after seeding (l0 = spacing) and a little divergence
    return x.ravel().astype(float), y.ravel().astype(float), np.full(n_side * n_side, 1.2 * SPACING)


def test_a_lattice_has_no_pairs_and_one_close_pair_counts_twice():
    x, y, l = _lattice()
    share, closest = paired_share(x, y, l)
    assert share == 0.0 and closest == pytest.approx(SPACING)
    # particle 1 moved onto particle 0 to just inside, then just outside, the pair distance
    pair = PAIR_FRACTION * l[0]
    for distance, paired in ((0.99 * pair, True), (1.01 * pair, False)):
        xs = x.copy()
        xs[1] = xs[0] + distance
        share, closest = paired_share(xs, y, l)
        assert closest == pytest.approx(distance)
        assert share == (2 / x.size if paired else 0.0)
    assert paired_share(x[:1], y[:1], l[:1]) == (0.0, float("inf"))


def _particles_nc(path, lon, lat, length):
    with netCDF4.Dataset(path, "w") as nc:
        nc.createDimension("trajectory", lon.shape[0])
        nc.createDimension("time", lon.shape[1])
        t = nc.createVariable("time", "f8", ("time",))
        t.units = "seconds since 2020-01-01 00:00:00"
        t.calendar = "standard"
        t[:] = np.arange(lon.shape[1]) * 3600.0
        for name, values in (("lon", lon), ("lat", lat), ("smoothing_length", length)):
            v = nc.createVariable(name, "f8", ("trajectory", "time"), fill_value=np.nan)
            v[:] = values


def test_record_and_warning_from_particles_nc(tmp_path):
    proj = LocalProjection(121.0, 40.0)
    x, y, l = _lattice()
    n = x.size
    lon0, lat0 = proj.inverse(x, y)
    # three output times: none paired; 4 particles in 2 pairs (4 % > WARN_SHARE); one particle
    # retired (NaN) and one pair left (2 %)
    xs1 = x.copy()
    xs1[1], xs1[3] = x[0] + 10.0, x[2] + 10.0
    lon1, lat1 = proj.inverse(xs1, y)
    lon2, lat2 = lon1.copy(), lat1.copy()
    lon2[3] = lat2[3] = np.nan
    lon = np.column_stack([lon0, lon1, lon2])
    lat = np.column_stack([lat0, lat1, lat2])
    _particles_nc(tmp_path / "particles.nc", lon, lat, np.tile(l[:, None], (1, 3)))
    r = pairing_record(tmp_path / "particles.nc", proj)
    json.dumps(r, allow_nan=False)
    assert r["largest_share"] == pytest.approx(4 / n) and r["largest_share_time"] == "2020-01-01T01:00:00Z"
    assert r["final_share"] == pytest.approx(2 / (n - 1))
    # the inverse-forward round trip through PROJ keeps the 10 m to well under a millimetre
    assert r["closest_pair_m"] == pytest.approx(10.0, abs=1e-3)
    assert 4 / n > WARN_SHARE
    warning = pairing_warning(r)
    assert "4.0% of the particles" in warning and "2020-01-01T01:00:00Z" in warning
    assert pairing_warning({**r, "largest_share": WARN_SHARE}) is None
