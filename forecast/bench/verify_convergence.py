"""Long verification studies behind two ``icedrift verify`` cases (issue 2):

- ``verify-ridging-convergence``: the 1-D ridging slope error against spacing and
  against the numerics that could dominate it (mEVP tolerance and iteration cap,
  fit margin, kernel, gradient correction, variable smoothing, Delta_min), with the
  observed order from a log-log fit (forecast.verify.dynamics_ridging.ridge_run).
- ``verify-mehlmann-lattices``: the Mehlmann et al. (2021) box at 8 km for 2 days
  on the regular lattice and on a jittered one; orientation histograms of the
  high-shear field and the figures docs/figures/mehlmann_box*.png.
- ``verify-hunke-box``: the Hunke (2001) box (CICE box2001) for 9 days, its checks,
  mEVP cost and the figure docs/figures/hunke_box.png.

Each row reports the process CPU seconds and the 1-minute load average. Results are
recorded in docs/solver.md ("1-D ridging", "The Mehlmann box figure" and "The Hunke box").
"""
from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from . import benchmark

FIGURES = Path(__file__).resolve().parents[2] / "docs" / "figures"
JITTER = 0.25  # spacings: each particle uniformly within +-1/4 spacing of its lattice site


def _load() -> float:
    return round(os.getloadavg()[0], 1)


# ---------------------------------------------------------------- ridging
RIDGING_SPACINGS = (2000.0, 1400.0, 1000.0, 700.0, 500.0)
RIDGING_VARIANTS = (("dt 60 s", {}), ("dt 300 s", {"dt": 300.0}),
                    ("dt 60 s, no wall reaction", {"wall_reaction": False}))


@benchmark("verify-ridging-convergence")
def ridging_convergence(quick: bool) -> dict:
    """Slope error against spacing at dt = 60 s (the verify case), beside dt = 300 s and the
    plain mirror ghosts (no wall reaction); the order from the coarsest four spacings."""
    from forecast.verify.dynamics_ridging import observed_order, ridge_run

    spacings = RIDGING_SPACINGS[:2] if quick else RIDGING_SPACINGS
    out: dict = {"load_start": _load()}
    for label, options in RIDGING_VARIANTS:
        rows = [ridge_run(s, **options) for s in spacings]
        out[label] = [{k: (round(v, 6) if isinstance(v, float) else v) for k, v in r.items()} for r in rows]
        out[f"{label}: order"] = round(observed_order(spacings[:4], [r["error"] for r in rows[:4]]), 2)
    out["load_end"] = _load()
    return out


ANCHOR = 16000.0  # m, a point inside the compact ridge at every spacing, for the reference lines


def ridging_figure(spacings=(1000.0, 700.0), hours: int = 48, path: Path = FIGURES / "ridging_profiles.png",
                   wall_reaction: bool = False, dt: float = 300.0) -> dict:
    """Final hbar profiles and the hourly slope error of the ridging strip (default mEVP
    numerics) at ``spacings``; writes ``path``. Returns the final errors. The defaults draw
    the state before the wall reaction (plain mirror ghosts, dt 300 s; docs/solver.md
    "1-D ridging"); ``wall_reaction=True, dt=60`` draws the verify case as it runs now."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from forecast.verify.dynamics_common import lattice_state, uniform_forcing
    from forecast.verify.dynamics_ridging import (INITIAL_THICKNESS, ROWS, STRIP_LENGTH, WIND, analytic_slope,
                                                  fitted_slope)
    from solver.model import DynamicsModel
    from solver.params import IceParams
    from solver.rheology import make_rheology

    params = IceParams(earth_rotation=0.0)
    expected = analytic_slope(params)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.2), constrained_layout=True)
    out = {}
    for spacing, colour in zip(spacings, ("C0", "C3", "C2")):
        state = lattice_state(int(round(STRIP_LENGTH / spacing)), ROWS, spacing, INITIAL_THICKNESS, lat=0.0)
        model = DynamicsModel(params, make_rheology("viscous-plastic", wall_reaction=wall_reaction),
                              walls=(-1.0e7, 0.0, STRIP_LENGTH, ROWS * spacing))
        model.initialise(state)
        forcing = uniform_forcing(state.n, u_air=WIND)
        errors = []
        for _ in range(hours):
            for _ in range(int(round(3600.0 / dt))):
                model.step(state, forcing, dt)
            slope, _ = fitted_slope(state.x, state.mean_thickness, state.floe_thickness, state.smoothing_length,
                                    2.0)
            errors.append(slope / expected - 1.0)
        order = np.argsort(state.x)
        x = state.x[order] / 1e3
        ax1.plot(x, state.mean_thickness[order], ".", ms=3, color=colour,
                 label=f"{spacing:g} m, max |u| {np.abs(state.u).max():.0e} m/s")
        anchor = int(np.argmin(np.abs(state.x - ANCHOR)))
        ax1.plot(x, state.mean_thickness[anchor] + expected * (state.x[order] - state.x[anchor]), "-", lw=0.8,
                 color=colour, alpha=0.6)
        ax2.plot(np.arange(1, hours + 1), 100.0 * np.array(errors), "-", color=colour, label=f"{spacing:g} m")
        out[f"{spacing:g}"] = round(errors[-1], 4)
    ax1.set_xlabel("x (km), wall at 20 km")
    ax1.set_ylabel("mean thickness hbar (m)")
    ax1.set_title(f"hbar after {hours} h (lines: analytic slope through x = 16 km)", fontsize=10)
    ax1.legend(fontsize=8)
    ax2.axhspan(-1.0, 1.0, color="0.9")
    ax2.set_ylim(-10.0, 20.0)
    ax2.set_xlabel("hours")
    ax2.set_ylabel("slope error (%)")
    ax2.set_title("hourly fitted slope / tau_a (1.059 P0)^-1 - 1 (grey: 1 %)", fontsize=10)
    ax2.legend(fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return out


# ---------------------------------------------------------------- Mehlmann box
def shear_orientation(x, y, shear, box: float, cell: float = 4000.0, smoothing: float = 8000.0,
                      background: float = 24000.0, wall_margin: float = 48000.0, top: float = 0.1) -> np.ndarray:
    """Orientation (degrees in [0, 180), from the x axis) of the linear features.

    log10 shear f is interpolated linearly onto a ``cell`` grid; the feature cells are
    the ``top`` fraction, among cells more than ``wall_margin`` from the walls (the
    wall shear layers would otherwise dominate), of the local contrast
    f - G_background * f (a band is a local maximum of the shear, whatever its level).
    The band direction is perpendicular to the dominant gradient of the structure
    tensor J = G_smoothing * (grad f grad f^T): theta_g = atan2(2 J_xy, J_xx - J_yy) / 2."""
    import matplotlib.tri as mtri
    from scipy.ndimage import gaussian_filter

    centres = (np.arange(int(box / cell)) + 0.5) * cell
    gx, gy = np.meshgrid(centres, centres)
    field = mtri.LinearTriInterpolator(mtri.Triangulation(x, y), np.log10(np.maximum(shear, 1e-12)))(gx, gy)
    f = np.ma.filled(field, np.nan)
    f = np.where(np.isfinite(f), f, np.nanmin(f))
    fy, fx = np.gradient(f, cell)
    s = smoothing / cell
    jxx, jyy, jxy = (gaussian_filter(a, s) for a in (fx * fx, fy * fy, fx * fy))
    band = (np.degrees(0.5 * np.arctan2(2.0 * jxy, jxx - jyy)) + 90.0) % 180.0
    contrast = f - gaussian_filter(f, background / cell, mode="nearest")
    interior = ((gx > wall_margin) & (gx < box - wall_margin) & (gy > wall_margin) & (gy < box - wall_margin))
    threshold = np.quantile(contrast[interior], 1.0 - top)
    return band[interior & (contrast >= threshold)]


def orientation_summary(angles: np.ndarray) -> dict:
    """Share of the high-shear cells within 10 deg of the lattice diagonals (45, 135)
    and of its axes (0, 90); a uniform distribution gives 0.222 for each."""
    def near(centres):
        return float(np.mean(np.min([np.abs((angles - c + 90.0) % 180.0 - 90.0) for c in centres], axis=0) <= 10.0))
    return {"diagonal_share": round(near((45.0, 135.0)), 3), "axis_share": round(near((0.0, 90.0)), 3)}


@benchmark("verify-mehlmann-lattices")
def mehlmann_lattices(quick: bool) -> dict:
    """8 km (quick: 16 km, 12 h) box for 2 days on the regular and the jittered lattice."""
    import matplotlib

    matplotlib.use("Agg")
    from forecast.bench.solver import _plot_mehlmann
    from forecast.verify.dynamics_mehlmann import BOX, forcing_share, intermittency, run_mehlmann

    spacing, hours = (16000.0, 12.0) if quick else (8000.0, 48.0)
    out: dict = {"load_start": _load()}
    angles = {}
    for name, jitter in (("lattice", 0.0), ("jittered", JITTER)):
        t0 = time.process_time()
        state, model, history = run_mehlmann(spacing, hours, jitter=jitter)
        cpu = time.process_time() - t0
        divergence, shear = model.strain_rates(state)
        suffix = "" if name == "lattice" else "_jittered"
        path = FIGURES / f"mehlmann_box{suffix}{'_quick' if quick else ''}.png"
        _plot_mehlmann(state, divergence, shear, hours, path)
        angles[name] = shear_orientation(state.x, state.y, shear, BOX)
        out[name] = {"jitter": jitter, "particles": state.n, "cpu_s": round(cpu, 1),
                     "mean_iterations": round(float(np.mean([d.iterations for d in history])), 1),
                     "max_speed": round(float(np.max(np.hypot(state.u, state.v))), 3),
                     "shear_share_top10pct": round(intermittency(shear), 3),
                     "forcing_share_top10pct": round(forcing_share(hours * 3600.0), 3),
                     **orientation_summary(angles[name]), "figure": str(path)}
    _plot_orientations(angles, FIGURES / f"mehlmann_orientation{'_quick' if quick else ''}.png", spacing)
    out["load_end"] = _load()
    return out


@benchmark("verify-hunke-box")
def hunke_box(quick: bool) -> dict:
    """The Hunke (2001) box (CICE box2001) for 9 days (quick: 1 day) at 1-h steps: the
    numbers of the ``dynamics-hunke-box`` case, the mEVP cost, and the figure
    docs/figures/hunke_box.png (concentration, speed and drift, divergence, shear)."""
    from forecast.verify.dynamics_hunke import hunke_case, run_hunke

    days = 1.0 if quick else 9.0
    out: dict = {"load_start": _load()}
    t0, c0 = time.perf_counter(), time.process_time()
    state, model, history, _ = run_hunke(days)
    out["run"] = {"days": days, "particles": state.n, "steps": len(history),
                  "wall_s": round(time.perf_counter() - t0, 1), "cpu_s": round(time.process_time() - c0, 1),
                  "mean_iterations": round(float(np.mean([d.iterations for d in history])), 1),
                  "max_iterations": int(max(d.iterations for d in history))}
    divergence, shear = model.strain_rates(state)
    path = FIGURES / f"hunke_box{'_quick' if quick else ''}.png"
    _plot_hunke(state, divergence, shear, days, path)
    out["figure"] = str(path)
    out["checks"] = {r.quantity: {"measured": r.measured, "tolerance": r.tolerance, "passed": r.passed}
                     for r in hunke_case(quick)}
    out["load_end"] = _load()
    return out


def _plot_hunke(state, divergence, shear, days: float, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.tri as mtri

    from forecast.verify.dynamics_hunke import BOX, CELLS

    path.parent.mkdir(parents=True, exist_ok=True)
    x, y = state.x / 1e3, state.y / 1e3
    tri = mtri.Triangulation(x, y)
    speed = np.hypot(state.u, state.v)
    fig, axes = plt.subplots(1, 4, figsize=(19, 4.6), constrained_layout=True)
    panels = [
        (state.concentration, "concentration A (1)", "Blues", (0.0, 1.0)),
        (speed, "ice speed (m/s) and drift", "magma", None),
        (divergence * 86400.0, "divergence (1/day)", "RdBu_r", (-0.05, 0.05)),
        (np.log10(np.maximum(shear * 86400.0, 1e-5)), "log10 shear (1/day)", "viridis", (-4, 0)),
    ]
    for ax, (values, label, cmap, lims) in zip(axes, panels):
        kwargs = {} if lims is None else {"vmin": lims[0], "vmax": lims[1]}
        im = ax.tripcolor(tri, values, shading="gouraud", cmap=cmap, **kwargs)
        ax.set_aspect("equal")
        ax.set_xlim(0, BOX / 1e3)
        ax.set_ylim(0, BOX / 1e3)
        ax.set_xlabel("x (km)")
        ax.set_ylabel("y (km)")
        ax.set_title(label)
        fig.colorbar(im, ax=ax, shrink=0.85)
    # every third particle of the lattice in each direction (particles keep their lattice order)
    k = np.arange(state.n)
    sub = (k % CELLS % 3 == 0) & (k // CELLS % 3 == 0)
    axes[1].quiver(x[sub], y[sub], state.u[sub], state.v[sub], color="white", scale=3.0, width=0.003)
    fig.suptitle(f"Hunke (2001) box (CICE box2001), {state.n} SPH particles at 16 km, mEVP, after {days:g} days")
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _plot_orientations(angles: dict, path: Path, spacing: float) -> None:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4), constrained_layout=True)
    bins = np.arange(0.0, 181.0, 7.5)
    for name, values in angles.items():
        ax.hist(values, bins=bins, density=True, histtype="step", lw=2, label=f"{name} ({values.size} cells)")
    for c in (45.0, 135.0):
        ax.axvline(c, color="grey", ls="--", lw=1)
    ax.axhline(1.0 / 180.0, color="k", ls=":", lw=1, label="uniform")
    ax.set_xlabel("feature orientation (deg from x axis; lattice diagonals dashed)")
    ax.set_ylabel("density (1/deg)")
    ax.set_title(f"Mehlmann box {spacing / 1e3:g} km: orientation of the shear bands\n"
                 "(top 10 % local shear contrast, > 48 km from the walls)", fontsize=10)
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _main() -> None:
    import json
    import sys

    name = sys.argv[1] if len(sys.argv) > 1 else "mehlmann"
    quick = "--quick" in sys.argv
    if name == "ridging-figure":
        print(json.dumps(ridging_figure(), indent=1))
        return
    if name == "ridging-figure-wall-reaction":
        print(json.dumps(ridging_figure(spacings=(1000.0, 700.0, 500.0), wall_reaction=True, dt=60.0,
                                        path=FIGURES / "ridging_profiles_wall_reaction.png"), indent=1))
        return
    fn = {"mehlmann": mehlmann_lattices, "hunke": hunke_box}.get(name, ridging_convergence)
    print(json.dumps(fn(quick), indent=1))


if __name__ == "__main__":
    _main()
