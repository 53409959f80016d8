"""Benchmark ``icedrift bench peer``: passive advection against OpenDrift (issue 7 section 4).

Scenario: the seed case's tidal currents (samples/liaodong_1999/tides.nc, M2/S2/K1/O1
with nodal corrections, forecast.tides) evaluated every 10 minutes on their own grid
and written as one CF NetCDF file of eastward/northward sea-water velocity. Both
models read that same file (bilinear in space, linear in time):
- icedrift: ``icedrift run`` of a scene with that file as its ocean forcing, zero wind,
  free drift, tilt from currents (ice in a current converges to the current: the
  tidal verification case), no thermodynamics, land "none", 24 h at dt 60 s;
- OpenDrift (Dagestad et al. 2018, GMD 11, 1405): OceanDrift with
  ``reader_netCDF_CF_generic`` on the same file, no wind drift, no diffusion, no land,
  Euler advection at dt 60 s, the same number of elements seeded at icedrift's own
  initial particle positions, in their order.
OpenDrift is installed only in a separate benchmark environment (default /tmp/odvenv,
``ICEDRIFT_OPENDRIFT_PYTHON`` overrides); the benchmark says so and stops when it is absent.
Both run as child processes under ``/usr/bin/time -v``: wall time and peak memory of the
whole process, and each model's main loop (icedrift: simulate_s of run.json; OpenDrift:
the wall time of ``run()``). The trajectory difference is the mean great-circle distance
between each particle's end points in the two models. The process CPU times (user +
system, all threads) are kept beside the wall times: on a shared machine the wall-time
ratio also measures how each process is scheduled.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import netCDF4
import numpy as np

from forecast.metrics import great_circle_km

from . import benchmark
from .endtoend import icedrift_command
from .scaling import cpu_seconds, peak_rss_mb

ROOT = Path(__file__).resolve().parents[2]
TIDES = ROOT / "samples" / "liaodong_1999" / "tides.nc"
START = np.datetime64("1999-02-08T06:00:00")
FIELD_STEP_S = 600          # s, time step of the written current field
DT = 60.0                   # s, both models
ICE_BOX = (121.3, 40.0, 121.9, 40.5)   # lon/lat box seeded with particles (open water of the bay)
OPENDRIFT_PYTHON = os.environ.get("ICEDRIFT_OPENDRIFT_PYTHON", "/tmp/odvenv/bin/python")

OPENDRIFT_SCRIPT = r'''
import json, sys, time
import numpy as np
from datetime import datetime, timedelta
t_import = time.perf_counter()
from opendrift.models.oceandrift import OceanDrift
from opendrift.readers import reader_netCDF_CF_generic, reader_constant
args = json.load(open(sys.argv[1]))
seeds = np.load(args["seeds"])
o = OceanDrift(loglevel=50)
o.add_reader([reader_netCDF_CF_generic.Reader(args["currents"]),
              reader_constant.Reader({"x_wind": 0.0, "y_wind": 0.0, "land_binary_mask": 0})])
o.set_config("general:use_auto_landmask", False)
o.set_config("environment:constant:horizontal_diffusivity", 0.0)
o.set_config("drift:vertical_advection", False)
o.set_config("drift:wind_uncertainty", 0.0)
o.set_config("drift:current_uncertainty", 0.0)
o.set_config("drift:advection_scheme", "euler")
o.set_config("general:coastline_action", "none")
start = datetime.fromisoformat(args["start"])
o.seed_elements(lon=seeds["lon"], lat=seeds["lat"], time=start, z=0.0)
t0 = time.perf_counter()
o.run(duration=timedelta(hours=args["hours"]), time_step=args["dt"], time_step_output=3600, outfile=None)
loop = time.perf_counter() - t0
lon = np.asarray(o.result["lon"].values if hasattr(o, "result") else o.history["lon"])
lat = np.asarray(o.result["lat"].values if hasattr(o, "result") else o.history["lat"])
np.savez(args["out"], lon=lon[:, -1], lat=lat[:, -1])
import opendrift
print(json.dumps({"main_loop_s": loop, "version": opendrift.__version__, "elements": int(lon.shape[0])}))
'''


def write_currents(path: Path, hours: float) -> None:
    """The seed's tidal currents on their grid every FIELD_STEP_S, as a CF NetCDF file."""
    from forecast.tides import HarmonicCurrents

    with netCDF4.Dataset(TIDES) as nc:
        names = [str(c) for c in nc["constituent"][:]]
        lat = np.asarray(nc["lat"][:], float)
        lon = np.asarray(nc["lon"][:], float)
        harmonic = HarmonicCurrents.from_amplitude_phase(
            names, np.asarray(nc["u_amplitude"][:], float), np.asarray(nc["u_phase"][:], float),
            np.asarray(nc["v_amplitude"][:], float), np.asarray(nc["v_phase"][:], float))
    steps = int(round(hours * 3600 / FIELD_STEP_S)) + 2
    with netCDF4.Dataset(path, "w") as nc:
        nc.Conventions = "CF-1.8"
        nc.title = "Liaodong Bay tidal currents from the seed case's harmonic constants"
        nc.createDimension("time", steps)
        nc.createDimension("lat", lat.size)
        nc.createDimension("lon", lon.size)
        t = nc.createVariable("time", "f8", ("time",))
        t.setncatts({"standard_name": "time", "units": "seconds since 1999-02-08 06:00:00", "calendar": "standard"})
        t[:] = np.arange(steps) * FIELD_STEP_S
        for name, values, units, std in (("lat", lat, "degrees_north", "latitude"),
                                         ("lon", lon, "degrees_east", "longitude")):
            v = nc.createVariable(name, "f8", (name,))
            v.setncatts({"standard_name": std, "units": units})
            v[:] = values
        uo = nc.createVariable("uo", "f4", ("time", "lat", "lon"))
        uo.setncatts({"standard_name": "eastward_sea_water_velocity", "units": "m s-1"})
        vo = nc.createVariable("vo", "f4", ("time", "lat", "lon"))
        vo.setncatts({"standard_name": "northward_sea_water_velocity", "units": "m s-1"})
        for k in range(steps):
            u, v, _, _ = harmonic.currents(START + np.timedelta64(k * FIELD_STEP_S, "s"))
            uo[k] = u
            vo[k] = v


def write_scene(folder: Path, hours: float, spacing_m: float) -> Path:
    """Ice (A = 1, h = 0.3 m inside ICE_BOX), a still atmosphere, and the scene file."""
    lat = np.arange(39.9, 41.01, 0.02)
    lon = np.arange(120.9, 122.51, 0.02)
    inside = ((lon[None, :] >= ICE_BOX[0]) & (lon[None, :] <= ICE_BOX[2])
              & (lat[:, None] >= ICE_BOX[1]) & (lat[:, None] <= ICE_BOX[3]))
    with netCDF4.Dataset(folder / "ice.nc", "w") as nc:
        nc.createDimension("lat", lat.size)
        nc.createDimension("lon", lon.size)
        for name, values, units, std in (("lat", lat, "degrees_north", "latitude"),
                                         ("lon", lon, "degrees_east", "longitude")):
            v = nc.createVariable(name, "f8", (name,))
            v.setncatts({"standard_name": std, "units": units})
            v[:] = values
        c = nc.createVariable("siconc", "f4", ("lat", "lon"))
        c.setncatts({"standard_name": "sea_ice_area_fraction", "units": "1"})
        c[:] = np.where(inside, 1.0, 0.0)
        h = nc.createVariable("sithick", "f4", ("lat", "lon"))
        h.setncatts({"standard_name": "sea_ice_thickness", "units": "m"})
        h[:] = np.where(inside, 0.3, 0.0)
    with netCDF4.Dataset(folder / "atmosphere.nc", "w") as nc:
        nc.createDimension("time", 2)
        nc.createDimension("lat", 2)
        nc.createDimension("lon", 2)
        t = nc.createVariable("time", "f8", ("time",))
        t.setncatts({"standard_name": "time", "units": "hours since 1999-02-08 06:00:00"})
        t[:] = [0.0, hours + 1.0]
        for name, values, units, std in (("lat", [39.0, 42.0], "degrees_north", "latitude"),
                                         ("lon", [120.0, 123.0], "degrees_east", "longitude")):
            v = nc.createVariable(name, "f8", (name,))
            v.setncatts({"standard_name": std, "units": units})
            v[:] = values
        for name, std, units, value in (("u10", "eastward_wind", "m s-1", 0.0), ("v10", "northward_wind", "m s-1", 0.0),
                                        ("t2m", "air_temperature", "K", 268.15)):
            v = nc.createVariable(name, "f4", ("time", "lat", "lon"))
            v.setncatts({"standard_name": std, "units": units})
            v[:] = value
    scene = folder / "scene.toml"
    scene.write_text(f'''name = "peer-advection"
start = 1999-02-08T06:00:00Z
duration_hours = {hours:g}

[domain]
bbox = [120.9, 39.9, 122.5, 41.0]
land = "none"

[ice]
file = "ice.nc"
spacing_m = {spacing_m:g}
min_concentration = 0.15

[forcing]
atmosphere = "atmosphere.nc"
ocean = "currents.nc"

[physics]
rheology = "free-drift"
thermodynamics = false
tilt = "from-currents"

[numerics]
dt_dynamics = {DT:g}
dt_max_factor = 1

[output]
interval_hours = 1
products = ["fields.nc", "particles.nc", "run.json"]
''')
    return scene


def _stderr_tail(proc: subprocess.CompletedProcess, chars: int = 600) -> str:
    """The child's own stderr, without the /usr/bin/time -v report."""
    text = proc.stderr.split("\tCommand being timed:")[0]
    return text.strip()[-chars:]


def _timed(command: list[str], timeout: float) -> tuple[subprocess.CompletedProcess, float | None]:
    if os.path.exists("/usr/bin/time"):
        command = ["/usr/bin/time", "-v"] + command
    import time

    start = time.perf_counter()
    proc = subprocess.run(command, capture_output=True, text=True, timeout=timeout)
    return proc, time.perf_counter() - start


@benchmark("peer")
def peer_benchmark(quick: bool) -> dict:
    if not Path(OPENDRIFT_PYTHON).exists():
        return {"skipped": f"OpenDrift's benchmark environment {OPENDRIFT_PYTHON} is absent "
                           f"(python -m venv /tmp/odvenv && /tmp/odvenv/bin/pip install opendrift)"}
    hours = 6.0 if quick else 24.0
    spacing = 2000.0 if quick else 500.0
    with tempfile.TemporaryDirectory(prefix="icedrift-peer-") as tmp:
        folder = Path(tmp)
        write_currents(folder / "currents.nc", hours)
        scene = write_scene(folder, hours, spacing)
        out = folder / "run"
        proc, wall = _timed(icedrift_command() + ["run", str(scene), "--out", str(out), "--quiet"], 3600)
        if proc.returncode != 0:
            return {"error": f"icedrift run failed: {_stderr_tail(proc)}"}
        info = json.loads((out / "run.json").read_text())
        with netCDF4.Dataset(out / "particles.nc") as nc:
            lon = np.ma.filled(nc["lon"][:].astype(float), np.nan)
            lat = np.ma.filled(nc["lat"][:].astype(float), np.nan)
        np.savez(folder / "seeds.npz", lon=lon[:, 0], lat=lat[:, 0])
        args = {"seeds": str(folder / "seeds.npz"), "currents": str(folder / "currents.nc"),
                "start": "1999-02-08T06:00:00", "hours": hours, "dt": DT, "out": str(folder / "od_end.npz")}
        (folder / "args.json").write_text(json.dumps(args))
        (folder / "od.py").write_text(OPENDRIFT_SCRIPT)
        od_proc, od_wall = _timed([OPENDRIFT_PYTHON, str(folder / "od.py"), str(folder / "args.json")], 3600)
        if od_proc.returncode != 0:
            return {"error": f"OpenDrift run failed: {_stderr_tail(od_proc)}"}
        od = json.loads([line for line in od_proc.stdout.splitlines() if line.startswith("{")][-1])
        ends = np.load(folder / "od_end.npz")
        distance = great_circle_km(lon[:, -1], lat[:, -1], ends["lon"], ends["lat"])
        travelled = great_circle_km(lon[:, 0], lat[:, 0], lon[:, -1], lat[:, -1])
    icedrift_loop = (info.get("timings_s") or {}).get("simulate_s")
    return {
        "hours": hours, "dt_s": DT, "particles": int(lon.shape[0]), "opendrift_version": od["version"],
        "load_average": os.getloadavg(),
        "icedrift_process_s": wall, "opendrift_process_s": od_wall,
        "icedrift_main_loop_s": icedrift_loop, "opendrift_main_loop_s": od["main_loop_s"],
        "process_ratio_icedrift_over_opendrift": wall / od_wall,
        "main_loop_ratio_icedrift_over_opendrift": (icedrift_loop / od["main_loop_s"]) if icedrift_loop else None,
        "icedrift_process_cpu_s": cpu_seconds(proc.stderr), "opendrift_process_cpu_s": cpu_seconds(od_proc.stderr),
        "icedrift_peak_rss_mb": peak_rss_mb(proc.stderr), "opendrift_peak_rss_mb": peak_rss_mb(od_proc.stderr),
        "end_point_difference_km_mean": float(np.nanmean(distance)),
        "end_point_difference_km_max": float(np.nanmax(distance)),
        "mean_distance_travelled_km": float(np.nanmean(travelled)),
        "python": sys.version.split()[0],
    }
