"""The seed case (Ji and Yue 2001; shared PHYSICS.md section 6) through the pipeline.

The sample scene samples/liaodong_1999/scene.toml runs as is, over the paper's whole 96 h
(about 3 s a run), once viscous-plastic and once as free drift, with the light products. What
the paper reports, and what is asserted:
- the ice drifts south/south-west (the centroid's bearing lies between 168.75 and 236.25 deg,
  compass points S to SW; docs/seed-case.md item 5), and most of it has passed south of
  JZ20-2 by 02-11 17:00;
- mean thickness and mean concentration decrease;
- the covered area grows to about 1.5 times;
- the mean velocity reverses with the tide (the along-axis component changes sign);
- free drift (no internal stress) has a less uniform velocity field (asserted) and more divergence
  (a strict expected failure: not reproduced, docs/seed-case.md item 3).
"""
from __future__ import annotations

import json
from pathlib import Path

import netCDF4
import numpy as np
import pytest

from forecast.pipeline import run_forecast
from forecast.scene import load_scene

SAMPLE = Path(__file__).resolve().parents[2] / "samples" / "liaodong_1999" / "scene.toml"
SEED_HOURS = 96.0
LIGHT = ['output.products=["fields.nc", "particles.nc", "report.json"]', "output.checkpoint_interval_hours=0"]

pytestmark = pytest.mark.skipif(not SAMPLE.exists(), reason="samples/liaodong_1999 is not in this checkout")


def _run(tmp_path_factory, label: str, *overrides: str):
    out = tmp_path_factory.mktemp(label)
    scene = load_scene(SAMPLE, [*LIGHT, *overrides])
    assert scene.duration_hours == SEED_HOURS, "the sample runs the paper's 96 h"
    run_forecast(scene, out)
    return out, json.loads((out / "report.json").read_text())


@pytest.fixture(scope="module")
def vp_run(tmp_path_factory):
    return _run(tmp_path_factory, "seed-vp")


@pytest.fixture(scope="module")
def free_drift_run(tmp_path_factory):
    return _run(tmp_path_factory, "seed-free", "physics.rheology=free-drift")


def _velocity_spread(particles_nc: Path) -> float:
    """Time mean of the particles' velocity standard deviation (m/s): how non-uniform the field is."""
    with netCDF4.Dataset(particles_nc) as nc:
        u = np.ma.filled(nc["u"][:].astype(float), np.nan)
        v = np.ma.filled(nc["v"][:].astype(float), np.nan)
    spread = np.sqrt(np.nanvar(u, axis=0) + np.nanvar(v, axis=0))
    return float(np.nanmean(spread[1:]))


def test_the_patch_is_the_seed_patch(vp_run):
    _, report = vp_run
    assert report["summary"]["active_particles"][0] == 49, "7 x 7 particles at 0.02 degrees (seed)"
    # the seed gives '35 cm' to the whole centimetre, so half a centimetre; the sample's rings of
    # 0.40-0.33 m average 0.346 m (docs/samples.md)
    assert report["summary"]["mean_thickness_m"][0] == pytest.approx(0.35, abs=0.005), "mean 35 cm (seed)"


def test_drift_is_towards_the_south(vp_run):
    _, report = vp_run
    assert report["drift"]["drift_north_km"] < 0


def test_drift_is_towards_the_south_or_south_west(vp_run):
    _, report = vp_run
    # "south/south-west": from compass point S (168.75-191.25 deg) to SW (213.75-236.25 deg)
    assert 168.75 < report["drift"]["drift_bearing_deg"] < 236.25


def test_mean_thickness_decreases(vp_run):
    _, report = vp_run
    series = report["summary"]
    assert series["mean_thickness_m"][-1] < series["mean_thickness_m"][0]


def test_mean_concentration_decreases(vp_run):
    _, report = vp_run
    series = report["summary"]
    assert series["mean_concentration"][-1] < series["mean_concentration"][0]


def test_mean_velocity_reverses_with_the_tide(vp_run):
    _, report = vp_run
    # the M2 current reverses every 6.21 h; the first half-cycle starts from rest and may
    # not count, hence one less than 2 * hours / 12.42 (and at least one)
    expected = max(1, int(2 * SEED_HOURS / 12.42) - 1)
    assert report["drift"]["along_axis_reversals"] >= expected


def test_free_drift_velocity_is_less_uniform(vp_run, free_drift_run):
    vp_out, _ = vp_run
    fd_out, _ = free_drift_run
    assert _velocity_spread(fd_out / "particles.nc") > _velocity_spread(vp_out / "particles.nc")


@pytest.mark.xfail(strict=True, reason="not reproduced, and not a numerical artefact: the viscous-plastic patch "
                                       "spreads by the same 1.36-1.39 (position-covariance area, 96 h) at 49, 225 "
                                       "and 841 particles and at a 100x tighter mEVP tolerance; its traction-free "
                                       "edge dilates as it shears (normal flow on the yield ellipse) and the tide's "
                                       "alternating shear ratchets it open, while free drift undoes each tidal half "
                                       "cycle (its patch divergence has a larger rms, 1.5e-6 1/s, but a mean of only "
                                       "1e-7 1/s) and the sample's forcing has no steady divergence "
                                       "(docs/seed-case.md, "
                                       "item 3; bench seed-free-edge; verify case dynamics-free-edge)")
def test_free_drift_diverges_more_than_viscous_plastic(vp_run, free_drift_run):
    _, vp = vp_run
    _, fd = free_drift_run
    assert fd["summary"]["relative_area"][-1] > vp["summary"]["relative_area"][-1]
    assert fd["summary"]["mean_concentration"][-1] < vp["summary"]["mean_concentration"][-1]


def test_most_ice_has_passed_jz20_2_and_the_area_has_grown(vp_run):
    out, report = vp_run
    assert report["summary"]["time"][-1] == "1999-02-12T06:00:00Z", "the paper's 96 h"
    scene = load_scene(SAMPLE)
    jz20 = next(p for p in scene.platforms if p.name == "JZ20-2")
    with netCDF4.Dataset(out / "particles.nc") as nc:
        index = int(np.argmin(np.abs(nc["time"][:] - 83.0)))  # 1999-02-11 17:00, 83 h after the start
        lat = np.ma.filled(nc["lat"][:, index].astype(float), np.nan)
    # the paper: "most of it has passed south of JZ20-2 by 02-11 17:00"
    assert np.mean(lat[np.isfinite(lat)] < jz20.lat) > 0.5
    series = report["summary"]
    # the paper: "about 1.5 times"; 1.3-1.7 allows for the synthetic forcing of the sample
    assert 1.3 <= series["relative_area"][-1] <= 1.7
    # the paper: mean thickness and mean concentration decrease over the 96 h
    assert series["mean_thickness_m"][-1] < series["mean_thickness_m"][0]
    assert series["mean_concentration"][-1] < series["mean_concentration"][0]
    # the paper: the ice melts (with the product's default 5 W/m2 instead of the sample's
    # 30 W/m2 ocean heat flux the volume grows, docs/seed-case.md)
    assert series["ice_volume_m3"][-1] < series["ice_volume_m3"][0]
