"""Benchmark ``icedrift bench pareto``: run time against error for real scenes (issue 7 section 1).

Every configuration is a full ``forecast.pipeline.run_forecast`` of the scene with
``--set`` overrides; its products are read back from fields.nc and particles.nc with
netCDF4 and compared with those of a converged reference run (finest spacing, smallest
dt, tight mEVP tolerance, gradient correction, multi-layer thermodynamics; at the
scene's own spacing, since another spacing seeds a different initial ice field, which
the "spacing" variants measure as part of their error) by the measures of :mod:`forecast.metrics`:
    - RMS error of siconc (concentration) and sivol (mean thickness A h, m) over all
      output times and the cells where either run has ice, and of sithick (floe
      thickness, m) over the cells where both runs define it (it is NaN without ice;
      :func:`forecast.metrics.rms_error_defined` says why);
    - IIEE at 0.15 (Goessling et al. 2016) at the final time, km2;
    - mean trajectory end-point error, km (each particle against the reference particle
      that started nearest to it, so that runs with another spacing compare too);
    - platform-site series: RMS error of the concentration series (no ice read as 0)
      and of the floe-thickness series (at the times both runs define it) in the output
      cell of each platform.
Each measure is made relative (to the reference's RMS thickness, mean thickness and
concentration over ice cells, its final ice area, its mean particle displacement, its
site-series RMS),
and the largest relative error of a configuration is its error. Cost is the process
CPU time (all threads, ``time.process_time``) of the simulation stage, from the first
"simulate" progress report to the "products" one (ingest, seeding and products are the
same for every configuration); on the shared machine CPU time is far steadier than wall
time. The wall time of the simulation (run.json simulate_s) is kept beside it. A configuration
is on the Pareto front when no other has both lower cost and lower error.

Issue 7 asks that the default reach the reference within 5% in each measure at no more
than 5% of the reference's cost; the result states both numbers and the verdict.
"""
from __future__ import annotations

import json
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import netCDF4
import numpy as np

from forecast.metrics import (cell_areas, endpoint_error_km, great_circle_km, iiee, relative_to, rms_error,
                              rms_error_defined, series_rms)

from . import benchmark

ROOT = Path(__file__).resolve().parents[2]
FIGURES = ROOT / "docs" / "figures"
WITHIN = 0.05          # issue 7: within 5% of the reference in each measure
COST_SHARE = 0.05      # issue 7: at no more than 5% of its cost


@dataclass(frozen=True)
class Variant:
    name: str
    sets: tuple[str, ...]


#: the fixed-step and the adaptive runs of forecast.timestep (docs/bench/adaptive-steps.md)
FIXED_STEPS = ("numerics.dt_max_factor=1", "numerics.thermo_max_coarsening=1")
#: the reference converges on the increment rule (c~ 0.5: no stall at a tight tolerance)
REFERENCE_SETS = ("numerics.dt_dynamics=10", 'numerics.mevp_stopping="increment"', "numerics.mevp_tolerance=1e-9",
                  "numerics.mevp_max_iterations=5000",
                  "numerics.gradient_correction=true", "numerics.thermodynamics_model=multi-layer") + FIXED_STEPS

#: the sample's previous numerics (the product defaults): base step 60 s, forcing change 0.04,
#: error bound 5e-5 m/s
SEED_PREVIOUS = ("numerics.dt_dynamics=60", "numerics.dt_forcing_change=0.04", "numerics.mevp_error_tolerance=5e-5")

#: the seed's rows; each changes the sample's numerics (base step 300 s, forcing change 0.16,
#: mEVP error bound 1e-4 m/s) as named. The 6-h sweep (``icedrift bench pareto``) runs them all
SEED_VARIANTS = (
    Variant("default", ()),
    Variant("previous default (60 s base)", SEED_PREVIOUS),
    Variant("previous default, fixed dt 60 s", SEED_PREVIOUS + FIXED_STEPS),
    Variant("dt 30 s", ("numerics.dt_dynamics=30",)),
    Variant("dt 60 s", ("numerics.dt_dynamics=60",)),
    Variant("dt 120 s", ("numerics.dt_dynamics=120",)),
    Variant("dt 200 s", ("numerics.dt_dynamics=200",)),
    Variant("dt 600 s", ("numerics.dt_dynamics=600",)),
    Variant("dt 600 s, no adaptation", ("numerics.dt_dynamics=600", "numerics.mevp_adapt_residual=0")),
    Variant("fixed dt 300 s", FIXED_STEPS),
    Variant("forcing change 0.04", ("numerics.dt_forcing_change=0.04",)),
    Variant("mEVP error tol 5e-5", ("numerics.mevp_error_tolerance=5e-5",)),
    Variant("mEVP error tol 2e-5", ("numerics.mevp_error_tolerance=2e-5",)),
    Variant("mEVP error tol 2e-4", ("numerics.mevp_error_tolerance=2e-4",)),
    Variant("mEVP 50 it", ("numerics.mevp_max_iterations=50",)),
    Variant("mEVP increment rule 1e-6", ('numerics.mevp_stopping="increment"',)),
    Variant("mEVP increment rule 1e-8", ('numerics.mevp_stopping="increment"', "numerics.mevp_tolerance=1e-8",
                                         "numerics.mevp_max_iterations=2000")),
    Variant("EVP 120", ("numerics.rheology_method=evp", "numerics.evp_subcycles=120")),
    Variant("EVP 240", ("numerics.rheology_method=evp", "numerics.evp_subcycles=240")),
    Variant("Wendland", ("numerics.kernel=wendland",)),
    Variant("no gradient corr.", ("numerics.gradient_correction=false",)),
    Variant("zero-layer", ("numerics.thermodynamics_model=zero-layer",)),
    Variant("thermo coarsened x6", ("numerics.thermo_max_coarsening=6",)),
    Variant("free drift", ("physics.rheology=free-drift",)),
    Variant("VP, no free-drift skip", ("numerics.free_drift_below_m_s=0",)),
    Variant("spacing 0.04 deg", ("ice.spacing_deg=0.04",)),
    Variant("spacing 0.01 deg", ("ice.spacing_deg=0.01",)),
)

#: the rows compared over the seed's full 96 h (docs/bench/pareto.md)
SEED_96H_VARIANTS = tuple(v for v in SEED_VARIANTS if v.name not in (
    "dt 600 s, no adaptation", "EVP 120", "EVP 240", "Wendland", "VP, no free-drift skip", "spacing 0.04 deg",
    "spacing 0.01 deg"))

#: runs of each 96-h seed configuration, the cheapest counted (``_repeated``): 1-3 CPU s a run
SEED_96H_REPEATS = 3
#: the forecast's mEVP defaults made explicit (the error rule's unset bound is 50 x 1e-6 = 5e-5 m/s)
BOHAI_MEVP = ('numerics.mevp_stopping="error"', "numerics.mevp_tolerance=1e-6", "numerics.mevp_error_tolerance=5e-5",
              "numerics.mevp_max_iterations=500", "numerics.mevp_adapt_residual=5e-5")


def bohai_sets(dt: float, *extra: str, kernel: str = "gaussian", adaptive: bool = False) -> tuple[str, ...]:
    """Explicit Bohai numerics (so a row does not follow the scene's own choice): base step
    ``dt`` s, thermodynamics every max(600 s, dt), the kernel, the mEVP defaults, fixed steps unless ``adaptive``
    (then the adaptive step of forecast.timestep with its defaults, k <= 10 and k dt <= 3600 s),
    then ``extra``."""
    cap = max(1, min(10, int(3600.0 // dt)))     # the default cap, within the 3600 s limit of a step
    steps = (f"numerics.dt_max_factor={cap}", "numerics.thermo_max_coarsening=1") if adaptive else FIXED_STEPS
    return (f"numerics.dt_dynamics={dt:g}", f"numerics.dt_thermodynamics={max(600.0, dt):g}",
            f'numerics.kernel="{kernel}"', "numerics.dt_cfl=0.25", "numerics.dt_deformation_change=0.001",
            *steps, *BOHAI_MEVP, *extra)


#: the Bohai storm's reference, appended to REFERENCE_SETS (docs/bench/bohai-pareto.md): 54,701
#: particles make the seed's reference (dt 10 s, 5,000 increment-rule iterations) cost hours per
#: model hour, and at 1 km the increment rule stalls near 3e-7 m/s on a coastal cluster
#: (docs/bench/mevp-active-set.md), so the tight tolerance is the error rule's: dt 30 s fixed,
#: error bound 1e-5 m/s (a fifth of the default's; docs/bench/mevp-relaxation.md: about a fifth of
#: the default's velocity error), up to 2,000 iterations, thermodynamics every 600 s
BOHAI_REFERENCE = ("numerics.dt_dynamics=30", "numerics.dt_thermodynamics=600", 'numerics.mevp_stopping="error"',
                   "numerics.mevp_tolerance=1e-6", "numerics.mevp_error_tolerance=1e-5",
                   "numerics.mevp_max_iterations=2000", 'numerics.kernel="gaussian"')
#: every Bohai run (reference and variants) writes hourly products: the scene's 3-h interval
#: leaves a short window only its two ends
BOHAI_COMMON = ("output.interval_hours=1",)

#: the Bohai storm's sweep (docs/bench/bohai-pareto.md); "default" is the scene as shipped
BOHAI_VARIANTS = (
    Variant("default", ()),
    Variant("dt 60 s adaptive (previous numerics)", bohai_sets(60.0, adaptive=True)),
    Variant("adaptive 60 s, CFL 0.5, no deformation bound",
            bohai_sets(60.0, "numerics.dt_cfl=0.5", "numerics.dt_deformation_change=1", adaptive=True)),
    Variant("fixed dt 120 s", bohai_sets(120.0)),
    Variant("fixed dt 300 s", bohai_sets(300.0)),
    Variant("fixed dt 900 s", bohai_sets(900.0)),
    Variant("dt 120 s, mEVP error 1e-4", bohai_sets(120.0, "numerics.mevp_error_tolerance=1e-4")),
    Variant("dt 120 s, mEVP 100 it", bohai_sets(120.0, "numerics.mevp_max_iterations=100",
                                                 "numerics.mevp_adapt_residual=0")),
    Variant("dt 120 s, mEVP error 2e-4", bohai_sets(120.0, "numerics.mevp_error_tolerance=2e-4")),
    Variant("dt 200 s, mEVP error 2e-4", bohai_sets(200.0, "numerics.mevp_error_tolerance=2e-4")),
    Variant("Wendland, dt 120 s", bohai_sets(120.0, kernel="wendland")),
    Variant("Wendland, dt 120 s, mEVP error 2e-4",
            bohai_sets(120.0, "numerics.mevp_error_tolerance=2e-4", kernel="wendland")),
    Variant("Wendland, dt 900 s", bohai_sets(900.0, kernel="wendland")),
    Variant("dt 60 s, mEVP error 1e-5", bohai_sets(60.0, "numerics.mevp_error_tolerance=1e-5",
                                                    "numerics.mevp_max_iterations=2000")),
    Variant("free drift, dt 60 s adaptive", bohai_sets(60.0, "physics.rheology=free-drift", adaptive=True)),
)
#: ``icedrift bench pareto-bohai --quick``: a quarter hour of the storm
BOHAI_QUICK_VARIANTS = tuple(v for v in BOHAI_VARIANTS if v.name in (
    "default", "dt 60 s adaptive (previous numerics)", "fixed dt 300 s", "free drift, dt 60 s adaptive"))

SCENES = {
    "seed": (ROOT / "samples" / "liaodong_1999" / "scene.toml", ()),
    "bohai": (ROOT / "samples" / "bohai_storm" / "scene.toml", BOHAI_REFERENCE),
}
#: overrides every run of a scene gets, the reference's included
SCENE_COMMON = {"seed": (), "bohai": BOHAI_COMMON}


def run_variant(scene_path: Path, sets: tuple[str, ...], hours: float, out_dir: Path) -> dict:
    """Run the scene with overrides and read its products back."""
    from forecast.pipeline import run_forecast
    from forecast.scene import load_scene

    scene = load_scene(scene_path, [f"duration_hours={hours:g}", "output.checkpoint_interval_hours=0", *sets])
    marks: dict[str, float] = {}

    def progress(fraction: float, message: str) -> None:
        stage = message.split()[0] if message else ""
        if stage in ("simulate", "products") and stage not in marks:
            marks[stage] = time.process_time()

    result = run_forecast(scene, out_dir, progress=progress)
    cost = marks.get("products", 0.0) - marks.get("simulate", 0.0)
    book = json.loads((out_dir / "run.json").read_text()).get("bookkeeping", {})
    return {"cost_s": cost, "simulate_wall_s": result.timings.get("simulate_s"),
            "solver_iterations": book.get("solver_iterations"), "skips": book.get("skips", {}),
            **read_products(out_dir, scene)}


def read_products(out_dir: Path, scene) -> dict:
    """Fields, particle end points and platform series from fields.nc and particles.nc."""
    with netCDF4.Dataset(out_dir / "fields.nc") as nc:
        lat = np.asarray(nc["lat"][:], float)
        lon = np.asarray(nc["lon"][:], float)
        conc = np.ma.filled(nc["siconc"][:].astype(float), np.nan)
        thick = np.ma.filled(nc["sithick"][:].astype(float), np.nan)
        vol = np.ma.filled(nc["sivol"][:].astype(float), np.nan)
    with netCDF4.Dataset(out_dir / "particles.nc") as nc:
        plon = np.ma.filled(nc["lon"][:].astype(float), np.nan)
        plat = np.ma.filled(nc["lat"][:].astype(float), np.nan)
    sites = {}
    for platform in scene.platforms:
        j = int(np.argmin(np.abs(lat - platform.lat)))
        i = int(np.argmin(np.abs(lon - platform.lon)))
        sites[platform.name] = (conc[:, j, i], thick[:, j, i])
    return {"lat": lat, "lon": lon, "conc": conc, "thick": thick, "vol": vol, "start": (plon[:, 0], plat[:, 0]),
            "end": (plon[:, -1], plat[:, -1]), "sites": sites}


def _matched_reference(run: dict, ref: dict):
    """Reference end points of the reference particle starting nearest to each particle."""
    lon0, lat0 = run["start"]
    rlon0, rlat0 = ref["start"]
    if lon0.shape == rlon0.shape and np.array_equal(lon0, rlon0, equal_nan=True) \
            and np.array_equal(lat0, rlat0, equal_nan=True):
        return ref["end"]   # the same seeding: each particle's reference is itself (no N^2 search)
    ok = np.isfinite(rlon0) & np.isfinite(rlat0)
    candidates = np.flatnonzero(ok)
    nearest = np.empty(lon0.size, dtype=np.int64)
    for k in range(lon0.size):
        nearest[k] = candidates[np.argmin(great_circle_km(lon0[k], lat0[k], rlon0[ok], rlat0[ok]))]
    return ref["end"][0][nearest], ref["end"][1][nearest]


def errors(run: dict, ref: dict) -> dict:
    """Absolute and relative errors of ``run`` against ``ref`` (see the module docstring)."""
    if run["conc"].shape != ref["conc"].shape:
        raise ValueError(f"fields differ in shape: {run['conc'].shape} against {ref['conc'].shape}")
    areas = cell_areas(ref["lat"], ref["lon"])
    ice_ref = np.nan_to_num(ref["conc"]) > 0
    thick_defined = np.isfinite(ref["thick"])
    thick_scale = float(np.sqrt(np.mean(ref["thick"][thick_defined] ** 2))) if thick_defined.any() else 0.0
    vol_scale = float(np.sqrt(np.mean(np.nan_to_num(ref["vol"])[ice_ref] ** 2))) if ice_ref.any() else 0.0
    conc_scale = float(np.sqrt(np.mean(np.nan_to_num(ref["conc"])[ice_ref] ** 2))) if ice_ref.any() else 0.0
    final_area = float(np.sum(areas[np.nan_to_num(ref["conc"][-1]) > 0.15]))
    ref_lon, ref_lat = _matched_reference(run, ref)
    displacement = float(np.nanmean(great_circle_km(*ref["start"], *ref["end"])))
    out = {
        "rms_thickness_m": rms_error_defined(run["thick"], ref["thick"]),
        "rms_mean_thickness_m": rms_error(run["vol"], ref["vol"]),
        "rms_concentration": rms_error(run["conc"], ref["conc"]),
        "iiee_km2": iiee(run["conc"][-1], ref["conc"][-1], areas).total,
        "endpoint_km": endpoint_error_km(*run["end"], ref_lon, ref_lat),
    }
    site_errors, site_scales = [], []
    for name, (conc, thick) in ref["sites"].items():
        rconc, rthick = run["sites"][name]
        defined = np.isfinite(thick)
        site_errors += [series_rms(rconc, conc), rms_error_defined(rthick, thick)]
        site_scales += [series_rms(conc, np.zeros_like(conc)),
                        float(np.sqrt(np.mean(thick[defined] ** 2))) if defined.any() else 0.0]
    out["site_series_rms"] = float(max(site_errors, default=0.0))
    relative = {
        "rms_thickness_m": relative_to(out["rms_thickness_m"], thick_scale),
        "rms_mean_thickness_m": relative_to(out["rms_mean_thickness_m"], vol_scale),
        "rms_concentration": relative_to(out["rms_concentration"], conc_scale),
        "iiee_km2": relative_to(out["iiee_km2"], final_area),
        "endpoint_km": relative_to(out["endpoint_km"], displacement),
        "site_series_rms": max((relative_to(e, s) for e, s in zip(site_errors, site_scales)), default=0.0),
    }
    out["relative"] = relative
    out["max_relative"] = max(v for v in relative.values() if np.isfinite(v)) if relative else 0.0
    return out


def pareto_front(rows: list[dict]) -> list[str]:
    """Names of the rows that no other row beats in both cost and error."""
    front = []
    for row in rows:
        dominated = any(o["cost_s"] <= row["cost_s"] and o["max_relative"] <= row["max_relative"]
                        and (o["cost_s"] < row["cost_s"] or o["max_relative"] < row["max_relative"])
                        for o in rows if o is not row)
        if not dominated:
            front.append(row["name"])
    return front


def plot(scene_name: str, rows: list[dict], front: list[str], reference_cost: float, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5))
    for row in rows:
        on = row["name"] in front
        default = row["name"].startswith("default")
        marker = "*" if default else "o"
        ax.scatter(row["cost_s"], max(row["max_relative"], 1e-6), marker=marker, s=160 if default else 30,
                   color="tab:red" if on else "tab:gray", zorder=4 if default else 3)
        # the front, the default and the outliers are named; the cluster's rows are in the tables
        if on or default or row["max_relative"] > 2.0 * WITHIN:
            ax.annotate(row["name"], (row["cost_s"], max(row["max_relative"], 1e-6)), fontsize=7,
                        xytext=(5, -3 if default else 4), textcoords="offset points")
    ax.scatter([], [], color="tab:gray", s=30, label="other rows (docs/bench tables)")
    pts = sorted((r["cost_s"], max(r["max_relative"], 1e-6)) for r in rows if r["name"] in front)
    if pts:
        ax.plot(*zip(*pts), color="tab:red", lw=1, zorder=2, label="Pareto front")
    ax.axhline(WITHIN, color="tab:blue", ls="--", lw=0.8, label="5% of the reference")
    ax.axvline(COST_SHARE * reference_cost, color="tab:green", ls="--", lw=0.8, label="5% of the reference cost")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.margins(x=0.25)
    ax.set_xlabel("cost: CPU time of the simulation, s (2-core x86-64)")
    ax.set_ylabel("largest relative error against the reference")
    ax.set_title(f"icedrift run time against error: {scene_name} (reference {reference_cost:.0f} s)")
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _repeated(scene_path: Path, sets: tuple[str, ...], hours: float, out_dir: Path, repeats: int) -> dict:
    """``run_variant`` ``repeats`` times (the runs are deterministic: the products are the same
    to the bit), with the smallest cost: on the shared 2-core machine the same run's CPU time
    varies by 10-40 % from minute to minute (docs/bench/reruns-2026-12-14-late.md), and the
    noise only ever adds time."""
    runs = [run_variant(scene_path, sets, hours, out_dir) for _ in range(max(1, repeats))]
    best = min(runs, key=lambda r: r["cost_s"])
    return {**runs[-1], "cost_s": best["cost_s"], "costs_s": [r["cost_s"] for r in runs]}


def scene_pareto(name: str, hours: float, variants: tuple[Variant, ...], figure: bool = True,
                 repeats: int = 1, warm_up_hours: float = 0.0) -> dict:
    if name not in SCENES:
        raise ValueError(f"unknown pareto scene {name!r}: choose one of {', '.join(SCENES)} or mehlmann")
    scene_path, reference_extra = SCENES[name]
    common = SCENE_COMMON.get(name, ())
    with tempfile.TemporaryDirectory(prefix=f"icedrift-pareto-{name}-") as tmp:
        # untimed runs of the reference's and the default's numerics first (a scene whose rows
        # cost a few CPU s): the first call of a kernel specialisation in the process (numba
        # loading it from its cache, about 0.1 s) would otherwise fall on the reference and
        # on the first row that uses it
        if warm_up_hours > 0.0:
            for sets in (REFERENCE_SETS + reference_extra + common, common):
                run_variant(scene_path, sets, min(hours, warm_up_hours), Path(tmp) / "warm-up")
        reference = _repeated(scene_path, REFERENCE_SETS + reference_extra + common, hours, Path(tmp) / "reference",
                              repeats)
        rows = []
        for variant in variants:
            run = _repeated(scene_path, common + variant.sets, hours, Path(tmp) / f"v{len(rows)}", repeats)
            row = {"name": variant.name, "sets": list(variant.sets), "cost_s": run["cost_s"], "costs_s": run["costs_s"],
                   **errors(run, reference)}
            rows.append(row)
    front = pareto_front(rows)
    default = next(r for r in rows if r["name"] == "default")
    out = {
        "hours": hours, "load_average": os.getloadavg(),
        "reference_sets": list(REFERENCE_SETS + reference_extra + common), "reference_cost_s": reference["cost_s"],
        "reference_costs_s": reference["costs_s"], "repeats": repeats,
        "front": front, "default_on_front": "default" in front,
        "default_max_relative_error": default["max_relative"],
        "default_cost_share": default["cost_s"] / reference["cost_s"],
        "default_meets_5_percent": bool(default["max_relative"] <= WITHIN
                                        and default["cost_s"] <= COST_SHARE * reference["cost_s"]),
        "rows": rows,
    }
    if figure:
        path = FIGURES / f"pareto_{name}.png"
        plot(name, rows, front, reference["cost_s"], path)
        out["figure"] = str(path.relative_to(ROOT))
    return out


@benchmark("pareto")
def pareto_benchmark(quick: bool) -> dict:
    if quick:
        quick_variants = tuple(v for v in SEED_VARIANTS if v.name in ("default", "dt 600 s", "mEVP error tol 2e-4",
                                                                      "free drift"))
        return {"seed": scene_pareto("seed", 3.0, quick_variants, figure=False, warm_up_hours=1.0),
                "mehlmann": mehlmann_pareto(64000.0, 6.0, figure=False)}
    seed_96h = scene_pareto("seed", 96.0, SEED_96H_VARIANTS, figure=False, repeats=SEED_96H_REPEATS,
                            warm_up_hours=1.0)
    plot("seed, 96 h", seed_96h["rows"], seed_96h["front"], seed_96h["reference_cost_s"],
         FIGURES / "pareto_seed_96h.png")
    return {"seed_96h": seed_96h, "seed": scene_pareto("seed", 6.0, SEED_VARIANTS, warm_up_hours=1.0),
            "mehlmann": mehlmann_pareto(16000.0, 24.0)}


@benchmark("pareto-bohai")
def bohai_benchmark(quick: bool) -> dict:
    """The Bohai storm's sweep over its first hour (quick: the first quarter hour, four rows)."""
    if quick:
        return {"bohai": scene_pareto("bohai", 0.25, BOHAI_QUICK_VARIANTS, figure=False)}
    return {"bohai": scene_pareto("bohai", 1.0, BOHAI_VARIANTS)}


#: the box's reference: dt 300 s, the increment rule at 1e-9 m/s with up to 3,000 iterations
MEHLMANN_REFERENCE = {"dt": 300.0, "mevp_stopping": "increment", "mevp_tolerance": 1e-9,
                      "mevp_max_iterations": 3000, "gradient_correction": True}
#: name, overrides: ``dt`` (s; the box's own 1800 s unless given), ``rheology`` ("free-drift"),
#: and fields of forecast.scene.Numerics
MEHLMANN_VARIANTS = (
    ("default (dt 1800 s)", {}),
    ("dt 600 s", {"dt": 600.0}),
    ("dt 3600 s", {"dt": 3600.0}),
    ("mEVP error tol 1e-5", {"mevp_error_tolerance": 1e-5}),
    ("mEVP error tol 1e-4", {"mevp_error_tolerance": 1e-4}),
    ("mEVP error tol 2e-4", {"mevp_error_tolerance": 2e-4}),
    ("mEVP increment rule 1e-6", {"mevp_stopping": "increment"}),
    ("mEVP increment rule 1e-4", {"mevp_stopping": "increment", "mevp_tolerance": 1e-4}),
    ("mEVP 100 it", {"mevp_max_iterations": 100}),
    ("dt 3600 s, mEVP error tol 1e-4", {"dt": 3600.0, "mevp_error_tolerance": 1e-4}),
    ("EVP 120", {"rheology_method": "evp"}),
    ("Wendland", {"kernel": "wendland"}),
    ("no gradient corr.", {"gradient_correction": False}),
    ("free drift", {"rheology": "free-drift"}),
)


def run_mehlmann_variant(spacing: float, hours: float, dt: float = 1800.0, rheology: str = "viscous-plastic",
                         **numerics) -> dict:
    """The Mehlmann box (forecast.verify.dynamics_mehlmann) with one configuration; returns
    the particles' end state and the process CPU time of the stepping. ``numerics`` are
    fields of forecast.scene.Numerics; the rest are the scene defaults, and the stress
    solver is built from them as forecast.simulation builds it (the error rule with its
    bound and c~, the iteration cap, kernel, gradient correction)."""
    from forecast.scene import Numerics
    from forecast.simulation import stress_solver
    from forecast.verify.dynamics_common import lattice_state, uniform_forcing
    from forecast.verify.dynamics_mehlmann import BOX, mehlmann_params, mehlmann_wind
    from solver.model import DynamicsModel

    num = Numerics(**numerics)
    n_side = int(round(BOX / spacing))
    state = lattice_state(n_side, n_side, spacing,
                          thickness=lambda x, y: 0.3 + 0.005 * (np.sin(0.06e-3 * x) + np.sin(0.03e-3 * y)), lat=90.0)
    solver = stress_solver(rheology, num)
    model = DynamicsModel(mehlmann_params(), solver, kernel=num.kernel, gradient_correction=num.gradient_correction,
                          walls=(0.0, 0.0, BOX, BOX))
    model.initialise(state)
    u_water = 0.01 * (2.0 * state.y / BOX - 1.0)
    v_water = 0.01 * (1.0 - 2.0 * state.x / BOX)
    x0, y0 = state.x.copy(), state.y.copy()
    start = time.process_time()
    for n in range(int(round(hours * 3600.0 / dt))):
        ua, va = mehlmann_wind(state.x, state.y, (n + 0.5) * dt)
        model.step(state, uniform_forcing(state.n, ua, va, u_water, v_water), dt)
    cost = time.process_time() - start
    return {"cost_s": cost, "x0": x0, "y0": y0, "x": state.x.copy(), "y": state.y.copy(),
            "thick": state.mean_thickness.copy(), "conc": state.concentration.copy(), "box": BOX}


def _binned(run: dict, cell: float) -> np.ndarray:
    """Mean particle concentration per square cell of the box (NaN where no particle)."""
    n = int(round(run["box"] / cell))
    i = np.clip((run["x"] / cell).astype(int), 0, n - 1)
    j = np.clip((run["y"] / cell).astype(int), 0, n - 1)
    total = np.zeros((n, n))
    count = np.zeros((n, n))
    np.add.at(total, (j, i), run["conc"])
    np.add.at(count, (j, i), 1.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / count, np.nan)


def mehlmann_errors(run: dict, ref: dict, spacing: float) -> dict:
    """Per-particle RMS of mean thickness and concentration, IIEE on a 2-spacing grid,
    end-point error; relative to the reference's RMS values, ice area and displacement.
    The box has no platforms: no site series."""
    cell = 2.0 * spacing
    a, b = _binned(run, cell), _binned(ref, cell)
    areas = np.full(a.shape, (cell / 1000.0) ** 2)
    displacement = float(np.mean(np.hypot(ref["x"] - ref["x0"], ref["y"] - ref["y0"]))) / 1000.0
    out = {
        "rms_thickness_m": float(np.sqrt(np.mean((run["thick"] - ref["thick"]) ** 2))),
        "rms_concentration": float(np.sqrt(np.mean((run["conc"] - ref["conc"]) ** 2))),
        "iiee_km2": iiee(a, b, areas).total,
        "endpoint_km": float(np.mean(np.hypot(run["x"] - ref["x"], run["y"] - ref["y"]))) / 1000.0,
        "site_series_rms": float("nan"),
    }
    relative = {
        "rms_thickness_m": relative_to(out["rms_thickness_m"], float(np.sqrt(np.mean(ref["thick"] ** 2)))),
        "rms_concentration": relative_to(out["rms_concentration"], float(np.sqrt(np.mean(ref["conc"] ** 2)))),
        "iiee_km2": relative_to(out["iiee_km2"], float(np.sum(areas[np.nan_to_num(b) > 0.15]))),
        "endpoint_km": relative_to(out["endpoint_km"], displacement),
    }
    out["relative"] = relative
    out["max_relative"] = max(relative.values())
    return out


def mehlmann_pareto(spacing: float, hours: float, figure: bool = True) -> dict:
    """The box's sweep. Every configuration first runs an untimed hour: a variant costs
    0.02-1 CPU s, and the first call of a kernel specialisation in the process (numba
    loading it from its cache, 0.02-0.1 s) would otherwise fall on whichever row used it
    first."""
    warm_up = min(hours, 1.0)
    run_mehlmann_variant(spacing, warm_up, **MEHLMANN_REFERENCE)
    reference = run_mehlmann_variant(spacing, hours, **MEHLMANN_REFERENCE)
    rows = []
    for name, options in MEHLMANN_VARIANTS:
        run_mehlmann_variant(spacing, warm_up, **options)
        run = run_mehlmann_variant(spacing, hours, **options)
        rows.append({"name": name, "sets": [f"{k}={v}" for k, v in options.items()], "cost_s": run["cost_s"],
                     **mehlmann_errors(run, reference, spacing)})
    front = pareto_front(rows)
    default = rows[0]
    out = {"spacing_m": spacing, "hours": hours, "load_average": os.getloadavg(),
           "reference": MEHLMANN_REFERENCE, "reference_cost_s": reference["cost_s"], "front": front,
           "default_on_front": default["name"] in front, "default_max_relative_error": default["max_relative"],
           "default_cost_share": default["cost_s"] / reference["cost_s"],
           "default_meets_5_percent": bool(default["max_relative"] <= WITHIN
                                           and default["cost_s"] <= COST_SHARE * reference["cost_s"]),
           "rows": rows}
    if figure:
        path = FIGURES / "pareto_mehlmann.png"
        plot("Mehlmann box", rows, front, reference["cost_s"], path)
        out["figure"] = str(path.relative_to(ROOT))
    return out


def table_markdown(result: dict) -> str:
    """A markdown table of one scene's rows (for docs/bench/pareto.md)."""
    head = ("| configuration | cost CPU s | rel. error (max) | RMS h m | RMS A h m | RMS A | IIEE km2 "
            "| end point km | site RMS | front |\n|---|---|---|---|---|---|---|---|---|---|\n")
    def number(value) -> str:
        if value is None or not np.isfinite(value):
            return "n/a"
        return f"{value:.3g}"

    lines = []
    for r in sorted(result["rows"], key=lambda r: r["cost_s"]):
        cells = [number(r.get(k)) for k in ("cost_s", "max_relative", "rms_thickness_m", "rms_mean_thickness_m",
                                            "rms_concentration", "iiee_km2", "endpoint_km", "site_series_rms")]
        front = "yes" if r["name"] in result["front"] else ""
        lines.append(f"| {r['name']} | " + " | ".join(cells) + f" | {front} |")
    return head + "\n".join(lines) + "\n"


def scene_variants(which: str, hours: float) -> tuple[Variant, ...]:
    """The variants ``python -m forecast.bench.pareto WHICH HOURS`` sweeps."""
    if which == "bohai":
        return BOHAI_VARIANTS
    if which == "seed":
        return SEED_96H_VARIANTS if hours >= 96.0 else SEED_VARIANTS
    raise ValueError(f"unknown pareto scene {which!r}: choose one of {', '.join(SCENES)} or mehlmann")


def main(argv: list[str]) -> dict:
    which = argv[0] if argv else "seed"
    hours = float(argv[1]) if len(argv) > 1 else 24.0
    if which == "mehlmann":
        return mehlmann_pareto(float(argv[2]) if len(argv) > 2 else 16000.0, hours)
    variants = scene_variants(which, hours)
    if which == "seed" and hours >= 96.0:
        res = scene_pareto(which, hours, variants, figure=False, repeats=SEED_96H_REPEATS, warm_up_hours=1.0)
        plot(f"{which}, {hours:g} h", res["rows"], res["front"], res["reference_cost_s"],
             FIGURES / f"pareto_{which}_{hours:g}h.png")
        return res
    return scene_pareto(which, hours, variants, warm_up_hours=1.0 if which == "seed" else 0.0)


if __name__ == "__main__":
    import sys

    res = main(sys.argv[1:])
    print(json.dumps(res, default=str))
    print(table_markdown(res))
