"""Tidal currents from harmonic constants (forecast.tides, forecast.readers.tidal)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pyTMD.predict
import xarray as xr

from forecast.readers import open_reader
from forecast.tides import HarmonicCurrents, modified_julian_day

from .readers.product_files import BOX, write_tides

EAST, NORTH = "eastward_sea_water_velocity", "northward_sea_water_velocity"
M2_PERIOD_HOURS = 12.4206012      # Doodson speed 28.9841042 deg/h


def m2_by_hand(time, amplitude, phase_deg):
    """M2 current from first principles: U = f A cos(V + u - g), dU/dt = -f A omega sin(...).

    Mean longitudes of the Moon (s) and Sun (h) and the lunar node (N) from Meeus,
    Astronomical Algorithms (1998) ch. 47 / Simon et al. (1994), with Julian centuries T
    from J2000; V = 2 (15 t_hours) - 2 s + 2 h (Doodson: 2 tau with tau = 15 t - s + h);
    f = 1.0004 - 0.0373 cos N + 0.0002 cos 2N, u = -2.14 sin N degrees (Schureman 1958,
    table 2; Pugh and Woodworth 2014, table 4.3)."""
    mjd = modified_julian_day([time])[0]
    centuries = (mjd + 2400000.5 - 2451545.0) / 36525.0
    s = 218.3164477 + 481267.88123421 * centuries
    h = 280.46646 + 36000.76983 * centuries
    node = np.radians(125.04452 - 1934.136261 * centuries)
    hours = (mjd % 1.0) * 24.0
    greenwich = 30.0 * hours - 2.0 * s + 2.0 * h
    f = 1.0004 - 0.0373 * np.cos(node) + 0.0002 * np.cos(2 * node)
    u = -2.14 * np.sin(node)
    angle = np.radians(greenwich + u - phase_deg)
    omega = 2 * np.pi / (M2_PERIOD_HOURS * 3600.0)
    return f * amplitude * np.cos(angle), -f * amplitude * omega * np.sin(angle)


def test_m2_matches_hand_calculation(tmp_path):
    path = write_tides(tmp_path / "m2.nc", constituents=("m2",), u_amp=[0.5], u_phase=[40.0],
                       v_amp=[0.3], v_phase=[130.0])
    reader = open_reader(path, "tides", bbox=BOX)
    lon, lat = np.array([121.3, 121.9]), np.array([40.2, 40.7])
    for hours in np.arange(0.0, 50.0, 4.3):
        time = np.datetime64("1999-02-08T06:00:00") + np.timedelta64(int(hours * 3600), "s")
        values, rates = reader.get_with_rates([EAST, NORTH], time, lon, lat)
        for name, amplitude, phase in ((EAST, 0.5, 40.0), (NORTH, 0.3, 130.0)):
            expected, expected_rate = m2_by_hand(time, amplitude, phase)
            # the hand series are truncated (f to 1e-4, u to 0.01 deg) and the ephemerides
            # differ from pyTMD's ASTRO5 by < 1e-3 deg: together < 3e-4 of the amplitude
            np.testing.assert_allclose(values[name], expected, atol=3e-4 * amplitude)
            np.testing.assert_allclose(rates[name], expected_rate, atol=3e-4 * amplitude * 1.4e-4)


def test_matches_pytmd_time_series(tmp_path):
    """The grid sum equals pyTMD.predict.time_series on the same constants (GOT)."""
    rng = np.random.default_rng(4)
    constituents = ("m2", "s2", "k1", "o1")
    amp, phase = rng.uniform(0.05, 0.6, 4), rng.uniform(0, 360, 4)
    path = write_tides(tmp_path / "t.nc", constituents=constituents, u_amp=amp, u_phase=phase,
                       v_amp=amp[::-1], v_phase=phase[::-1])
    reader = open_reader(path, "tides", bbox=BOX)
    times = np.datetime64("1999-02-08T00:00:00") + np.arange(0, 96, 5) * np.timedelta64(3600, "s")
    ours = np.array([reader.get([EAST], t, np.array([121.0]), np.array([40.0]))[EAST][0] for t in times])
    constants = xr.Dataset({c: xr.DataArray(np.array([amp[k] * np.exp(-1j * np.radians(phase[k]))]), dims=("point",))
                            for k, c in enumerate(constituents)})
    days = (times - np.datetime64("1992-01-01T00:00:00")).astype("timedelta64[s]").astype(float) / 86400.0
    reference = pyTMD.predict.time_series(days, constants, corrections="GOT").values.ravel()
    # float32 storage of amplitudes and phases: 1e-7 relative, 1e-5 deg
    np.testing.assert_allclose(ours, reference, atol=1e-6)


def test_rate_is_the_time_derivative(tmp_path):
    reader = open_reader(write_tides(tmp_path / "t.nc"), "tides", bbox=BOX)
    lon, lat = np.array([121.5]), np.array([40.5])
    t = np.datetime64("1999-02-09T03:00:00")
    step = np.timedelta64(60, "s")
    plus = reader.get([EAST], t + step, lon, lat)[EAST]
    minus = reader.get([EAST], t - step, lon, lat)[EAST]
    _, rates = reader.get_with_rates([EAST], t, lon, lat)
    # centred difference error: dt^2 omega^3 A / 6 ~ 60^2 * (1.4e-4)^3 * 0.9 / 6 = 1.5e-9 m/s2
    np.testing.assert_allclose(rates[EAST], (plus - minus) / 120.0, atol=1e-9)


def test_small_constituents_dropped_and_reported(tmp_path):
    path = write_tides(tmp_path / "t.nc", constituents=("m2", "k1"), u_amp=[0.5, 2e-4], u_phase=[0, 0],
                       v_amp=[0.2, 1e-4], v_phase=[0, 0])
    reader = open_reader(path, "tides", bbox=BOX, min_tide_amplitude=1e-3)
    assert reader.harmonics.constituents == ("m2",)
    assert list(reader.dropped) == ["k1"]
    assert "dropped below 0.001 m/s: k1" in reader.provenance[EAST]


def test_spatially_varying_constants_interpolate_linearly(tmp_path):
    lon = np.arange(120.0, 123.01, 0.1)
    lat = np.arange(39.0, 41.51, 0.1)
    amplitude = 0.2 + 0.1 * (lon[None, :] - 120.0) + 0.0 * lat[:, None]
    path = write_tides(tmp_path / "t.nc", constituents=("m2",), lon=lon, lat=lat, u_amp=[amplitude],
                       u_phase=[25.0], v_amp=[amplitude], v_phase=[25.0])
    reader = open_reader(path, "tides", bbox=BOX)
    time = np.datetime64("1999-02-10T00:00:00")
    points = np.array([120.55, 121.234, 122.4])
    got = reader.get([EAST], time, points, np.full(3, 40.0))[EAST]
    uniform = HarmonicCurrents.from_amplitude_phase(("m2",), np.ones((1, 1, 1)), np.full((1, 1, 1), 25.0),
                                                    np.ones((1, 1, 1)), np.full((1, 1, 1), 25.0))
    unit = uniform.currents(time)[0][0, 0]
    # same phase everywhere, so the current is the amplitude (linear in lon) times the unit
    # wave: exact under bilinear interpolation up to float32 storage (1e-7)
    np.testing.assert_allclose(got, (0.2 + 0.1 * (points - 120.0)) * unit, atol=1e-6)


def test_land_cells_take_the_nearest_sea_constants(tmp_path):
    lon = np.arange(120.0, 123.01, 0.1)
    lat = np.arange(39.0, 41.51, 0.1)
    land = np.zeros((lat.size, lon.size), bool)
    land[:, lon > 122.0] = True
    path = write_tides(tmp_path / "t.nc", lon=lon, lat=lat, land=land)
    reader = open_reader(path, "tides", bbox=BOX)
    time = np.datetime64("1999-02-10T00:00:00")
    inland = reader.get([EAST, NORTH], time, np.array([122.6]), np.array([40.0]))
    coast = reader.get([EAST, NORTH], time, np.array([121.95]), np.array([40.0]))
    for name in (EAST, NORTH):
        assert np.isfinite(inland[name]).all()
        # uniform constants at sea, so the filled land value equals the sea value (float32)
        np.testing.assert_allclose(inland[name], coast[name], atol=1e-6)


def test_between_whole_hours_matches_pytmd():
    """Between pyTMD's hourly evaluations the arguments are advanced at omega with the
    nodal part interpolated; compare with pyTMD called at the time itself."""
    from forecast.tides import nodal_arguments

    constituents = ("m2", "s2", "k1", "o1", "n2", "k2", "p1", "q1")
    ones = np.ones((len(constituents), 1, 1))
    phases = np.linspace(0, 315, len(constituents))[:, None, None]
    harmonics = HarmonicCurrents.from_amplitude_phase(constituents, ones, phases, ones, phases)
    for time in ("1999-02-08T23:59:00", "1999-02-09T00:01:07", "1999-02-09T00:30:00", "1999-02-09T05:59:59"):
        t = np.datetime64(time)
        f, u, greenwich = nodal_arguments([t], constituents)
        expected = np.sum(f[0] * np.cos(greenwich[0] + u[0] - np.radians(phases[:, 0, 0])))
        # interpolating the slow nodal part over an hour errs by ~1e-10 per constituent
        np.testing.assert_allclose(harmonics.currents(t)[0][0, 0], expected, atol=1e-8)


def test_points_equal_the_grid_sum_interpolated(tmp_path):
    """Constants varying randomly from cell to cell (so interpolation matters); points
    inside, on a node, beyond the edge (clamped) and at a non-finite position; the seed
    case's real tides file too."""
    from pathlib import Path

    rng = np.random.default_rng(11)
    lon = np.arange(120.0, 123.01, 0.1)
    lat = np.arange(39.0, 41.51, 0.1)
    shape = (lat.size, lon.size)
    path = write_tides(tmp_path / "t.nc", lon=lon, lat=lat,
                       u_amp=[rng.uniform(0.0, 0.8, shape) for _ in range(4)],
                       u_phase=[rng.uniform(0, 360, shape) for _ in range(4)],
                       v_amp=[rng.uniform(0.0, 0.8, shape) for _ in range(4)],
                       v_phase=[rng.uniform(0, 360, shape) for _ in range(4)])
    seed_tides = Path(__file__).resolve().parents[2] / "samples" / "liaodong_1999" / "tides.nc"
    readers = [open_reader(path, "tides", bbox=BOX), open_reader(seed_tides, "tides", bbox=(120.9, 39.9, 122.5, 41.0))]
    px = np.concatenate([rng.uniform(120.9, 122.5, 300), [121.0, 119.0, 124.0, np.nan]])
    py = np.concatenate([rng.uniform(39.9, 41.0, 300), [40.0, 40.5, 42.0, 40.0]])
    for reader in readers:
        harmonics, geometry = reader.harmonics, reader.geometry
        for time in ("1999-02-08T06:00:00", "1999-02-09T17:31:10", "1999-02-11T23:59:30"):
            t = np.datetime64(time, "ns")
            points = harmonics.at_points(t, geometry, px, py)
            grid = harmonics.on_grid_at_points(t, geometry, px, py)
            for ours, theirs in zip(points, grid):
                np.testing.assert_array_equal(np.isnan(ours), np.isnan(theirs))
                assert np.nanmax(np.abs(theirs)) > 0.0
                # the same linear operations in another order: rounding only (1e-16
                # relative per operation, a few dozen operations per value)
                np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-13 * np.nanmax(np.abs(theirs)))


def test_sample_takes_the_cheaper_path(tmp_path, monkeypatch):
    """Points when there are no more of them than grid cells, the grid sum otherwise."""
    reader = open_reader(write_tides(tmp_path / "t.nc"), "tides", bbox=BOX)
    harmonics = reader.harmonics
    cells = harmonics.eastward[0].size
    called = []
    monkeypatch.setattr(type(harmonics), "at_points", lambda self, *a: called.append("points") or (0, 0, 0, 0))
    monkeypatch.setattr(type(harmonics), "on_grid_at_points", lambda self, *a: called.append("grid") or (0, 0, 0, 0))
    t = np.datetime64("1999-02-09T00:00:00", "ns")
    for n in (1, cells, cells + 1):
        reader.get_with_rates([EAST, NORTH], t, np.full(n, 121.0), np.full(n, 40.0))
    assert called == ["points", "points", "grid"]


def test_hourly_references_from_blocks_equal_one_pytmd_call_per_hour():
    """The nodal arguments computed for a block of hours at once are the values of one
    pyTMD call per hour, to the last bit, across block boundaries and backwards steps."""
    from forecast.tides import REFERENCE_BLOCK, REFERENCE_INTERVAL_S, nodal_arguments

    constituents = ("m2", "s2", "k1", "o1", "n2", "k2", "p1", "q1")
    ones = np.ones((len(constituents), 1, 1))
    harmonics = HarmonicCurrents.from_amplitude_phase(constituents, ones, 0 * ones, ones, 0 * ones)
    first = int(np.datetime64("1999-02-08T06:00:00", "s").astype(np.int64)) // REFERENCE_INTERVAL_S
    slots = list(range(first, first + REFERENCE_BLOCK + 5)) + [first + 3, first - 7, first + 2 * REFERENCE_BLOCK]
    for slot in slots:
        f, u, greenwich = nodal_arguments([np.datetime64(slot * REFERENCE_INTERVAL_S, "s")], constituents)
        np.testing.assert_array_equal(harmonics._reference(slot), f[0] * np.exp(1j * (greenwich[0] + u[0])))


def test_tables_on_disk_give_pytmds_values_and_spare_its_import(tmp_path, monkeypatch):
    """The names, speeds and hourly references from the cache folder are pyTMD's values
    to the last bit; a process that finds them there does not import pyTMD; an
    unreadable table is recomputed."""
    import subprocess
    import sys
    from pathlib import Path

    from forecast import tides

    monkeypatch.setenv("ICEDRIFT_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(tides, "_TABLES", {})
    constituents = ("m2", "s2", "k1", "o1")
    assert tides.canonical_constituents(["M2 ", "s2", "K1", "o1"]) == constituents
    block = int(np.datetime64("1999-02-08T06:00:00", "s").astype(np.int64)) // 3600 // tides.REFERENCE_BLOCK
    first = tides.reference_block(constituents, block)
    speeds = tides.cached_angular_speeds(constituents)
    files = sorted(p.name for p in (tmp_path / "tides").iterdir())
    assert [f.split("-")[0] for f in files] == ["names", "omega", "rotor"]
    monkeypatch.setattr(tides, "_TABLES", {})
    np.testing.assert_array_equal(tides.reference_block(constituents, block), first)
    np.testing.assert_array_equal(tides.cached_angular_speeds(constituents), speeds)
    np.testing.assert_array_equal(speeds, tides.angular_speeds(constituents))
    slots = block * tides.REFERENCE_BLOCK + np.array([0, 57, tides.REFERENCE_BLOCK - 1])
    f, u, greenwich = tides.nodal_arguments((slots * 3600).astype("datetime64[s]"), constituents)
    np.testing.assert_array_equal(first[slots - block * tides.REFERENCE_BLOCK], f * np.exp(1j * (greenwich + u)))

    root = Path(__file__).resolve().parents[2]
    script = ("import sys; from forecast import tides; import numpy as np; "
              f"tides.canonical_constituents(['M2 ', 's2', 'K1', 'o1']); h = tides.HarmonicCurrents({constituents!r}, "
              "np.ones((4, 2, 2), complex), np.ones((4, 2, 2), complex)); "
              f"h._reference({int(slots[1])}); print('pyTMD' in sys.modules)")
    env = {"ICEDRIFT_CACHE_DIR": str(tmp_path), "PYTHONPATH": str(root), "PATH": "/usr/bin:/bin"}
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False", out.stderr

    rotor_file = next((tmp_path / "tides").glob("rotor-*.npz"))
    rotor_file.write_bytes(b"not a table")
    monkeypatch.setattr(tides, "_TABLES", {})
    np.testing.assert_array_equal(tides.reference_block(constituents, block), first)
    with np.load(rotor_file) as npz:
        np.testing.assert_array_equal(npz["rotor"], first)


def test_unknown_constituent_is_named_and_not_cached(tmp_path, monkeypatch):
    import pytest

    from forecast import tides

    monkeypatch.setenv("ICEDRIFT_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(tides, "_TABLES", {})
    with pytest.raises(ValueError, match="unknown tidal constituent 'zz9'"):
        tides.canonical_constituents(["m2", "zz9"])
    assert not (tmp_path / "tides").exists() or not list((tmp_path / "tides").glob("names-*"))


def test_table_of_other_names_or_shapes_is_recomputed(tmp_path, monkeypatch, caplog):
    """A readable table that does not hold the arrays expected (a truncated block, a file
    written by other code) is recomputed with pyTMD and rewritten, with a warning."""
    from forecast import tides

    monkeypatch.setenv("ICEDRIFT_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(tides, "_TABLES", {})
    constituents = ("m2", "k1")
    block = int(np.datetime64("1999-02-08T06:00:00", "s").astype(np.int64)) // 3600 // tides.REFERENCE_BLOCK
    first = tides.reference_block(constituents, block)
    rotor_file = next((tmp_path / "tides").glob("rotor-*.npz"))
    for arrays in ({"rotor": first[:10]}, {"other": first}):
        with open(rotor_file, "wb") as fh:
            np.savez(fh, **arrays)
        monkeypatch.setattr(tides, "_TABLES", {})
        caplog.clear()
        with caplog.at_level("WARNING", logger="forecast.tides"):
            np.testing.assert_array_equal(tides.reference_block(constituents, block), first)
        assert "recomputing with pyTMD" in caplog.text and rotor_file.name in caplog.text
        with np.load(rotor_file) as npz:
            np.testing.assert_array_equal(npz["rotor"], first)


def test_pytmd_caches_inside_icedrifts_cache_when_home_cannot_be_written(tmp_path):
    """pyTMD makes its cache folder when imported (under $HOME unless PYTMD_CACHE_DIR is set).
    A service account whose home cannot be written ran tides into a FileNotFoundError from
    inside that import; the import now caches under ICEDRIFT_CACHE_DIR, and without a
    writable one the error names the variables. A fresh interpreter: this one has pyTMD."""
    import os
    import subprocess
    import sys

    code = ("from forecast.errors import UserError\n"
            "from forecast.tides import _pytmd_constituents\n"
            "try:\n    _pytmd_constituents()\nexcept UserError as exc:\n    print('refused:', exc)\n"
            "else:\n    print('imported')\n")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTMD_CACHE_DIR", "ICEDRIFT_CACHE_DIR", "XDG_CACHE_HOME")}
    env["HOME"] = str(tmp_path / "missing" / "home")
    (tmp_path / "missing").write_text("a file, so no folder can be made under it")
    root = Path(__file__).resolve().parents[2]
    without = subprocess.run([sys.executable, "-c", code], env=env, cwd=root, capture_output=True, text=True,
                             timeout=120)
    assert "refused:" in without.stdout and "ICEDRIFT_CACHE_DIR" in without.stdout, without.stdout + without.stderr
    env["ICEDRIFT_CACHE_DIR"] = str(tmp_path / "cache")
    with_cache = subprocess.run([sys.executable, "-c", code], env=env, cwd=root, capture_output=True, text=True,
                                timeout=120)
    assert with_cache.stdout.strip() == "imported", with_cache.stdout + with_cache.stderr
    assert (tmp_path / "cache" / "pytmd").is_dir()
