"""Benchmark: the seed case end to end (samples/liaodong_1999), viscous-plastic and free drift.

Reports the wall time of each stage and the numbers that docs/seed-case.md sets beside
the paper's statements (drift, thickness, concentration, area, ice volume, reversals,
velocity spread, patch-scale divergence). ``python -m forecast.bench.seed_case VP_RUN
FREE_DRIFT_RUN OUT.png`` draws docs/figures/seed_vp_vs_free_drift.png from two run folders.

``seed-free-edge`` asks whether the viscous-plastic patch's spreading is numerical: the
same ice seeded at 0.02, 0.01 and 0.005 degrees (49, 225 and 841 particles), both
rheologies, and the 0.02-degree viscous-plastic run with the mEVP tolerance 100 times
tighter (docs/seed-case.md, item 3).
"""
from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

import netCDF4
import numpy as np

from forecast.bench import benchmark

SAMPLE = Path(__file__).resolve().parents[2] / "samples" / "liaodong_1999" / "scene.toml"


def velocity_spread(particles_nc: Path) -> np.ndarray:
    """Per output time, the particles' velocity standard deviation sqrt(var u + var v) (m/s)."""
    with netCDF4.Dataset(particles_nc) as nc:
        u = np.ma.filled(nc["u"][:].astype(float), np.nan)
        v = np.ma.filled(nc["v"][:].astype(float), np.nan)
    return np.sqrt(np.nanvar(u, axis=0) + np.nanvar(v, axis=0))


def patch_kinematics(particles_nc: Path) -> dict[str, np.ndarray]:
    """Per output time: the patch area relative to the start, sqrt(det cov(x, y)) of the
    particle positions (unchanged by shear, independent of the particle count for the
    same ice), and the patch-scale divergence and maximum shear rate (1/s) of the
    least-squares linear fit V = V0 + G (x - x0) to the particle velocities.
    Positions are taken in a local equirectangular frame (m)."""
    with netCDF4.Dataset(particles_nc) as nc:
        lon = np.ma.filled(nc["lon"][:].astype(float), np.nan)
        lat = np.ma.filled(nc["lat"][:].astype(float), np.nan)
        u = np.ma.filled(nc["u"][:].astype(float), np.nan)
        v = np.ma.filled(nc["v"][:].astype(float), np.nan)
    lat0 = float(np.nanmean(lat[:, 0]))
    x = np.radians(lon) * 6.371e6 * np.cos(np.radians(lat0))
    y = np.radians(lat) * 6.371e6
    times = x.shape[1]
    area = np.full(times, np.nan)
    divergence = np.full(times, np.nan)
    shear = np.full(times, np.nan)
    for t in range(times):
        ok = np.isfinite(x[:, t]) & np.isfinite(u[:, t])
        if ok.sum() < 3:
            continue
        area[t] = np.sqrt(np.linalg.det(np.cov(np.vstack([x[ok, t], y[ok, t]]))))
        design = np.c_[np.ones(ok.sum()), x[ok, t] - x[ok, t].mean(), y[ok, t] - y[ok, t].mean()]
        gu = np.linalg.lstsq(design, u[ok, t], rcond=None)[0]
        gv = np.linalg.lstsq(design, v[ok, t], rcond=None)[0]
        divergence[t] = gu[1] + gv[2]
        shear[t] = np.hypot(gu[1] - gv[2], gu[2] + gv[1])
    return {"area": area / area[0], "divergence": divergence, "shear": shear}


def comparison_figure(vp_run: Path, free_drift_run: Path, path: Path) -> None:
    """Area, concentration and velocity spread of a viscous-plastic and a free-drift run."""
    from forecast.report.figures import draw_comparison

    runs = {}
    for label, folder in (("viscous-plastic", Path(vp_run)), ("free drift", Path(free_drift_run))):
        report = json.loads((folder / "report.json").read_text())
        runs[label] = {"series": report["summary"], "spread": list(velocity_spread(folder / "particles.nc"))}
    draw_comparison(Path(path), runs, "Liaodong Bay 1999-02-08 06:00 + 96 h: viscous-plastic against free drift")


def _one(label: str, sets: list[str]) -> dict:
    from forecast.pipeline import run_forecast
    from forecast.scene import load_scene

    with tempfile.TemporaryDirectory() as folder:
        started = time.perf_counter()
        result = run_forecast(load_scene(SAMPLE, sets), Path(folder))
        wall = time.perf_counter() - started
        report = json.loads((Path(folder) / "report.json").read_text())
        spread = velocity_spread(Path(folder) / "particles.nc")
        kinematics = patch_kinematics(Path(folder) / "particles.nc")
    series, drift = report["summary"], report["drift"]
    divergence = kinematics["divergence"][1:]
    return {f"{label}_wall_s": round(wall, 2),
            f"{label}_simulate_s": round(result.timings["simulate_s"], 2),
            f"{label}_drift_km": round(drift["net_drift_km"], 2),
            f"{label}_drift_bearing_deg": round(drift["drift_bearing_deg"] or 0.0, 1),
            f"{label}_mean_thickness_start_end_m": f"{series['mean_thickness_m'][0]:.3f} -> {series['mean_thickness_m'][-1]:.3f}",
            f"{label}_mean_concentration_start_end": f"{series['mean_concentration'][0]:.3f} -> "
                                                     f"{series['mean_concentration'][-1]:.3f}",
            f"{label}_relative_area_end": round(series["relative_area"][-1], 3),
            f"{label}_ice_volume_start_end_m3": f"{series['ice_volume_m3'][0]:.4g} -> {series['ice_volume_m3'][-1]:.4g}",
            f"{label}_velocity_spread_m_s": round(float(np.nanmean(spread[1:])), 5),
            f"{label}_along_axis_reversals": drift["along_axis_reversals"],
            f"{label}_particles": int(series["active_particles"][0]),
            f"{label}_patch_area_end": round(float(kinematics["area"][-1]), 3),
            f"{label}_divergence_mean_1_s": float(f"{np.nanmean(divergence):.3g}"),
            f"{label}_divergence_rms_1_s": float(f"{np.sqrt(np.nanmean(divergence ** 2)):.3g}"),
            f"{label}_shear_mean_1_s": float(f"{np.nanmean(kinematics['shear'][1:]):.3g}")}


@benchmark("seed-case")
def seed_case(quick: bool) -> dict:
    """The 96-h seed case (quick: 12 h), VP and free drift."""
    hours = ["duration_hours=12"] if quick else []
    light = ["output.checkpoint_interval_hours=0"]
    results = _one("vp", hours + light)
    results.update(_one("free_drift", hours + light + ["physics.rheology=free-drift"]))
    return results


@benchmark("seed-free-edge")
def seed_free_edge(quick: bool) -> dict:
    """Is the viscous-plastic spreading numerical? The seed patch at 49, 225 and 841
    particles over the same ice, both rheologies, 96 h (quick: 24 h, 49 and 225), and the
    49-particle VP run with the mEVP tolerance 1e-8 m/s instead of 1e-6."""
    hours = ["duration_hours=24"] if quick else []
    light = ["output.checkpoint_interval_hours=0", 'output.products=["fields.nc", "particles.nc", "report.json"]']
    results = {}
    for spacing in (0.02, 0.01) if quick else (0.02, 0.01, 0.005):
        tag = f"{spacing:g}".replace("0.", "d")
        common = hours + light + [f"ice.spacing_deg={spacing:g}"]
        results.update(_one(f"vp_{tag}", common))
        results.update(_one(f"free_drift_{tag}", common + ["physics.rheology=free-drift"]))
    results.update(_one("vp_d02_tol1e-8", hours + light + ['numerics.mevp_stopping="increment"',
                                                           "numerics.mevp_tolerance=1e-8",
                                                           "numerics.mevp_max_iterations=5000"]))
    return results


def free_edge_figure(path: Path) -> None:
    """The idealised free patch of forecast/verify/dynamics_free_edge.py: area against
    time under a steady simple shear and under the oscillating tidal shear, viscous-plastic
    at 7 x 7 and 14 x 14 particles over the same ice, and free drift."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from forecast.verify.dynamics_free_edge import M2_PERIOD, run_patch

    fig = Figure(figsize=(8.0, 5.5), dpi=110)
    FigureCanvasAgg(fig)
    cases = (("shear", 24.0, "steady simple-shear current, 0.05 m/s across 12 km"),
             ("tidal-shear", 2 * M2_PERIOD / 3600, "M2 current 0.6 m/s along 30 deg, +0.048 m/s across 12 km"))
    for i, (kind, hours, title) in enumerate(cases):
        ax = fig.add_subplot(2, 1, i + 1)
        for n, rheology, style in ((7, "viscous-plastic", "-"), (14, "viscous-plastic", "--"), (7, "free-drift", "-")):
            series: list = []
            run_patch(n, rheology, kind, hours, series=series)
            t, a = np.array(series).T
            ax.plot(t, a, style, lw=1.3, label=f"{rheology}, {n} x {n}")
        ax.set_title(title, fontsize=8)
        ax.set_ylabel("patch area / initial (1)", fontsize=8)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
    ax.set_xlabel("hours since the start")
    fig.suptitle("A free 12 km patch (h 0.35 m, A 0.95, P0 1e4 N/m2): viscous-plastic dilation at the free edge",
                 fontsize=9)
    fig.subplots_adjust(hspace=0.4)
    fig.savefig(path, format="png", metadata={"Software": None})


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--free-edge":
        free_edge_figure(Path(sys.argv[2]))
    elif len(sys.argv) == 4:
        comparison_figure(Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3]))
    else:
        raise SystemExit("usage: python -m forecast.bench.seed_case VP_RUN FREE_DRIFT_RUN OUT.png\n"
                         "       python -m forecast.bench.seed_case --free-edge OUT.png")
