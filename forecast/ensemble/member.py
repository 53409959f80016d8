"""One ensemble member, run as a dask task on a worker.

``run_member(inputs, scene, digest, perturbation)`` perturbs the shared inputs
(forecast.ensemble.perturbations), seeds, builds the model and the same simulation and
writers as the deterministic pipeline (fields.nc and particles.nc on the output
schedule, no checkpoints), runs it inside a worker-local temporary folder, and returns
what the ensemble products need as arrays: the gridded fields and each platform's site
series and risk entry. Nothing is left on the worker's disk, so a member can run on any
machine of a cluster; the result travels back through dask.
"""
from __future__ import annotations

import os
import shutil
import socket
import tempfile
import time as wallclock
from dataclasses import dataclass, field
from pathlib import Path

import netCDF4
import numpy as np

from forecast.ensemble.perturbations import MemberPerturbation, perturbed_inputs, perturb_scene
from forecast.errors import UserError

FIELDS = ("siconc", "sithick", "sivol")


@dataclass
class PlatformSeries:
    """One platform in one member: the site series and the deterministic risk entry."""

    name: str
    concentration: np.ndarray   # 1, per output time
    floe_thickness: np.ndarray  # m, NaN without ice
    first_arrival: int | None   # output-time index of the first concentration >= 0.15
    max_thickness_m: float      # m, largest floe thickness with ice (0 when none arrives)
    load_mn: float              # MN, governing load at max_thickness_m
    risk_level: str


@dataclass
class MemberResult:
    member: int
    times_hours: np.ndarray                 # hours since the scene start
    lat: np.ndarray                         # degrees north, cell centres
    lon: np.ndarray                         # degrees east
    cell_area: np.ndarray                   # m2 (lat, lon)
    water: np.ndarray                       # bool (lat, lon)
    fields: dict[str, np.ndarray]           # siconc (1), sithick (m), sivol (m): (time, lat, lon), NaN no ice
    platforms: list[PlatformSeries] = field(default_factory=list)
    particles: int = 0
    wall_s: float = 0.0
    host: str = ""
    pid: int = 0
    warnings: list[str] = field(default_factory=list)


def _read_fields(path: Path):
    with netCDF4.Dataset(path) as nc:
        fields = {name: np.ma.filled(nc[name][:].astype(np.float32), np.float32(np.nan)) for name in FIELDS}
        return (np.asarray(nc["time"][:], float), np.asarray(nc["lat"][:], float), np.asarray(nc["lon"][:], float),
                np.asarray(nc["cell_area"][:], float), np.asarray(nc["water"][:], bool), fields)


def _platforms(scene, inputs, particles_nc: Path) -> list[PlatformSeries]:
    from forecast.risk import assess_platform, site_series

    if not scene.platforms:
        return []
    sites = site_series(particles_nc, inputs.projection, [(p.lon, p.lat) for p in scene.platforms],
                        scene.physics.ice_density, scene.numerics.kernel)
    out = []
    for platform, series in zip(scene.platforms, sites):
        entry = assess_platform(platform, series, scene.physics.ice_density, scene.physics.water_density)
        present = np.asarray(series.concentration) >= entry["ice_threshold_concentration"]
        first = int(np.argmax(present)) if present.any() else None
        out.append(PlatformSeries(platform.name, np.asarray(series.concentration, float),
                                  np.asarray(series.floe_thickness, float), first,
                                  float(entry["max_thickness_m"] or 0.0),
                                  float(entry["load"]["force_mn"]) if first is not None else 0.0,
                                  entry["risk_level"]))
    return out


@dataclass
class MemberFailure:
    """A member refused with a UserError (bad input, unstable configuration): returned,
    not raised, so that dask does not retry what would fail the same way again."""

    member: int
    kind: str
    message: str


def run_member(inputs, scene, digest: str, perturbation: MemberPerturbation) -> MemberResult | MemberFailure:
    """Run one member (see the module docstring). ``inputs``: the shared, preloaded
    forecast.pipeline.Inputs; ``scene``: the unperturbed scene; ``digest``: its digest.
    Other failures raise, and dask retries them."""
    try:
        return _run_member(inputs, scene, digest, perturbation)
    except UserError as exc:
        # the message speaks of the scene's inputs; the member saw them perturbed
        return MemberFailure(perturbation.member, type(exc).__name__,
                             f"{exc}; this member's perturbation: {perturbation.summary()}")


def _run_member(inputs, scene, digest: str, perturbation: MemberPerturbation) -> MemberResult:
    from forecast.pipeline import build_simulation, seed
    from forecast.simulation import build_model, warning_summary

    started = wallclock.perf_counter()
    member_scene = perturb_scene(scene, perturbation)
    member_inputs = perturbed_inputs(inputs, perturbation, member_scene.ice.min_concentration)
    state, _ = seed(member_scene, member_inputs)
    model = build_model(member_scene, member_inputs, state)
    work = Path(tempfile.mkdtemp(prefix=f"icedrift-member-{perturbation.member:04d}-"))
    try:
        simulation, _, _, _ = build_simulation(member_scene, member_inputs, model, work, digest)
        try:
            simulation.run()
        finally:
            simulation.close()
        times, lat, lon, area, water, fields = _read_fields(work / "fields.nc")
        platforms = _platforms(member_scene, member_inputs, work / "particles.nc")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return MemberResult(perturbation.member, times, lat, lon, area, water, fields, platforms, int(state.n),
                        wallclock.perf_counter() - started, socket.gethostname(), os.getpid(),
                        warning_summary(model.book))
