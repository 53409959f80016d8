"""The water turning angle theta_w (PHYSICS.md section 2: tau_w = A rho_w C_w |U_w - V|
R(theta_w) (U_w - V)) through DynamicsModel, against the analytic steady free drift
(forecast.verify.dynamics_common.free_drift_steady) on every velocity update that
carries it: the free-drift step (fused and general), the mEVP pseudo-iterations on full
lists (one thread) and on half lists (two threads), and EVP.

Isolated particles have no neighbours, so the internal stress is zero and the steady
velocity is that of free drift; active_set_bound = 0 makes mEVP iterate every particle
instead of handing it the free-drift step.
"""
from __future__ import annotations

import math

import numba
import numpy as np
import pytest

from forecast.errors import SceneError
from forecast.verify.dynamics_common import free_drift_steady, isolated_particles, uniform_forcing
from solver.model import DynamicsModel
from solver.params import IceParams
from solver.rheology import make_rheology

THICKNESS = 0.5          # m
LATITUDES = np.array([0.0, 40.0, 60.0, 75.0])
U_AIR = np.array([10.0, -6.0, 4.0, 15.0])
V_AIR = np.array([3.0, 12.0, -9.0, 0.0])
U_WATER, V_WATER = 0.1, -0.05

# parallel_threshold = 1: the parallel kernels even for these few particles (below it a
# step runs on one thread, with the serial compilations and the full lists)
PARALLEL = {"parallel_threshold": 1}
PATHS = [
    ("free-drift", {}, {}, 1),                                            # fused free-drift step, serial
    ("free-drift", {}, PARALLEL, 2),                                      # fused free-drift step, parallel
    ("free-drift", {}, {"neighbour_skin": 0.0}, 1),                       # general step
    ("viscous-plastic", {"active_set_bound": 0.0}, {}, 1),                # mEVP, full lists (solve_serial)
    ("viscous-plastic", {"active_set_bound": 0.0}, PARALLEL, 2),          # mEVP, half lists
    ("viscous-plastic", {"method": "evp", "active_set_bound": 0.0}, {}, 1),
    ("viscous-plastic", {"method": "evp", "active_set_bound": 0.0}, PARALLEL, 2),
]


def _run_to_steady(theta_deg, tilt="none", latitudes=LATITUDES, v_sign=1.0, rheology="free-drift", options=None,
                   model_options=None, threads=1):
    """The particles at ``latitudes`` after 2 days in the uniform wind and current (their
    northward components times ``v_sign``); returns (state, params)."""
    params = IceParams(water_turning_angle_deg=theta_deg, tilt=tilt)
    state = isolated_particles(latitudes.size, THICKNESS, 0.8, 2000.0, latitudes)
    model = DynamicsModel(params, make_rheology(rheology, **(options or {})), **(model_options or {}))
    model.initialise(state)
    forcing = uniform_forcing(state.n, u_air=U_AIR, v_air=v_sign * V_AIR, u_water=U_WATER, v_water=v_sign * V_WATER)
    before = numba.get_num_threads()
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    try:
        # the drag time rho_i h / (rho_w C_w |V - U_w|) is 320-490 s here: 2 days at
        # 600 s damp the inertial transient by hundreds of e-folds
        for _ in range(288):
            model.step(state, forcing, 600.0)
    finally:
        numba.set_num_threads(before)
    return state, params


def _steady_run(rheology, options, model_options, threads, theta_deg, tilt):
    state, params = _run_to_steady(theta_deg, tilt, rheology=rheology, options=options,
                                   model_options=model_options, threads=threads)
    f = 2.0 * params.earth_rotation * np.sin(np.radians(LATITUDES))
    expected = free_drift_steady(U_AIR, V_AIR, THICKNESS, f, u_water=U_WATER, v_water=V_WATER,
                                 water_turning_angle_deg=theta_deg, tilt_from_currents=tilt == "from-currents")
    return state, expected


@pytest.mark.parametrize("rheology, options, model_options, threads", PATHS)
@pytest.mark.parametrize("theta_deg", [25.0, -15.0])
@pytest.mark.parametrize("tilt", ["none", "from-currents"])
def test_steady_drift_with_a_turned_water_stress(rheology, options, model_options, threads, theta_deg, tilt,
                                                 half_kernel_counter):
    calls = half_kernel_counter()
    state, (ue, ve) = _steady_run(rheology, options, model_options, threads, theta_deg, tilt)
    parallel = rheology == "viscous-plastic" and threads > 1 and numba.config.NUMBA_NUM_THREADS > 1
    assert bool(calls) == parallel, "the half-list kernel runs exactly where it is meant to"
    error = np.hypot(state.u - ue, state.v - ve) / np.hypot(ue - U_WATER, ve - V_WATER)
    # relative to the drift through the water |V - U_w|. The steady balance is a fixed point
    # of each update, so what is left is the damped transient and the mEVP stopping
    # tolerance (1e-6 m/s increments): measured <= 6e-9 with mEVP, 3e-14 with free drift and
    # EVP. A turning angle of the wrong sign moves V - U_w by 2 sin(theta_w) (52-85 %),
    # degrees read as radians by tens of per cent.
    assert error.max() < 1e-6, (error, state.u, state.v, ue, ve)


def test_the_analytic_drift_turns_to_the_right_of_the_wind_in_still_water():
    """Without Coriolis and current, rho_w C_w |V| R(theta_w) V = rho_a C_a |U_a| U_a: V is the
    wind direction turned by -theta_w (to the right for theta_w > 0), at the 1.66 % speed."""
    ue, ve = free_drift_steady(10.0, 0.0, THICKNESS, 0.0, water_turning_angle_deg=25.0)
    # closed forms evaluated in another order: rounding only
    assert math.degrees(math.atan2(ve, ue)) == pytest.approx(-25.0, abs=1e-9)
    assert math.hypot(ue, ve) == pytest.approx(10.0 * math.sqrt(1.3 * 1.2e-3 / (1026.0 * 5.5e-3)), rel=1e-12)


SCENE = {"name": "mirror", "start": "2026-07-01T00:00:00Z", "duration_hours": 6,
               "domain": {"bbox": [160.0, -78.0, 170.0, -70.0]}, "ice": {"file": "ice.nc"},
               "forcing": {"atmosphere": "atmosphere.nc"}}


def _scene(bbox, theta_deg):
    from pathlib import Path

    from forecast.scene import scene_from_mapping

    data = {**SCENE, "domain": {"bbox": bbox}, "physics": {"water_turning_angle_deg": theta_deg}}
    return scene_from_mapping(data, Path("."))


def test_the_southern_hemisphere_drift_is_the_mirror_of_the_northern():
    """Mirroring a scene in the equator (lat -> -lat, v -> -v for wind and current) must
    mirror its drift: f changes sign, and so does the sense of the Ekman turning. The scene's
    theta_w is given as in the north; the angle the product hands the solver for a southern
    box (applied_turning_angle) must make the southern run the mirror image of the northern."""
    from forecast.scene import applied_turning_angle

    theta = 25.0
    north = applied_turning_angle(_scene([160.0, 70.0, 170.0, 78.0], theta))
    south = applied_turning_angle(_scene([160.0, -78.0, 170.0, -70.0], theta))
    assert north == theta and south == -theta, (north, south)

    north_run, _ = _run_to_steady(north)
    south_run, _ = _run_to_steady(south, latitudes=-LATITUDES, v_sign=-1.0)
    u_n, v_n, u_s, v_s = north_run.u, north_run.v, south_run.u, south_run.v
    # the two runs are exact mirrors in exact arithmetic; what is left is the damped
    # transient (hundreds of e-folds) and rounding. The scene's angle applied unchanged in
    # the south turns V - U_w by 2 theta_w = 50 degrees from the mirror (tens of per cent).
    scale = np.hypot(u_n - U_WATER, v_n - V_WATER)
    assert np.max(np.hypot(u_s - u_n, v_s + v_n) / scale) < 1e-9


def test_a_turning_angle_across_the_equator_is_refused():
    with pytest.raises(SceneError, match="water_turning_angle_deg = 25.0 in a box across the equator"):
        _scene([160.0, -5.0, 170.0, 5.0], 25.0)
    assert _scene([160.0, -5.0, 170.0, 5.0], 0.0).physics.water_turning_angle_deg == 0.0


def test_the_solver_refuses_a_turning_angle_without_a_unique_drift():
    """Below theta_w = -70.5 degrees the steady-drift equation has several roots; the solver
    takes +-60 at most (solver.params), the scene +-45."""
    with pytest.raises(ValueError, match="water_turning_angle_deg must be within"):
        IceParams(water_turning_angle_deg=-75.0)
    assert IceParams(water_turning_angle_deg=-60.0).water_turning_angle_deg == -60.0
