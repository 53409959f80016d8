"""The sea-surface tilt "ssh", -g grad(xi) (PHYSICS.md section 2), against the balance it
shares with "from-currents": over a sea surface in geostrophic balance with a steady
current U_g, f k x U_g = -g grad(xi), the two tilts are the same force. So with tilt "ssh"
and grad(xi) = (f / g) (v_g, -u_g), ice in that current without wind moves with it
(PHYSICS.md section 5 case 2), and with wind it drifts as the analytic steady free drift
with the from-currents tilt (forecast.verify.dynamics_common.free_drift_steady).
"""
from __future__ import annotations

import numpy as np
import pytest

from forecast.verify.dynamics_common import free_drift_steady, isolated_particles, uniform_forcing
from solver.model import DynamicsModel
from solver.params import IceParams
from solver.rheology import make_rheology

THICKNESS = 0.5          # m
LATITUDES = np.array([40.0, 60.0, 75.0])
U_WATER, V_WATER = 0.2, -0.1   # m/s, the geostrophic current


@pytest.mark.parametrize("rheology, options, wind", [("free-drift", {}, 0.0), ("free-drift", {}, 12.0),
                                                     ("viscous-plastic", {"active_set_bound": 0.0}, 12.0)])
def test_ssh_tilt_of_a_geostrophic_current_is_the_from_currents_tilt(rheology, options, wind):
    params = IceParams(tilt="ssh")
    state = isolated_particles(LATITUDES.size, THICKNESS, 0.8, 2000.0, LATITUDES)
    model = DynamicsModel(params, make_rheology(rheology, **options))
    model.initialise(state)
    u_air, v_air = wind * np.array([1.0, -0.6, 0.2]), wind * np.array([0.3, 0.8, -1.0])
    forcing = uniform_forcing(state.n, u_air=u_air, v_air=v_air, u_water=U_WATER, v_water=V_WATER)
    f = 2.0 * params.earth_rotation * np.sin(np.radians(LATITUDES))
    # f k x U_g = -g grad(xi): the sea surface rises to the right of the current
    forcing.ssh_grad_x = f * V_WATER / params.gravity
    forcing.ssh_grad_y = -f * U_WATER / params.gravity
    days = 2.0
    for _ in range(int(days * 86400.0 / 600.0)):
        model.step(state, forcing, 600.0)
    ue, ve = free_drift_steady(u_air, v_air, THICKNESS, f, u_water=U_WATER, v_water=V_WATER,
                               tilt_from_currents=True)
    error = np.hypot(state.u - ue, state.v - ve) / np.hypot(U_WATER, V_WATER)
    if wind == 0.0:
        # from rest, the ice is dragged to the current; as V reaches U_w the drag vanishes and
        # the approach is algebraic, |V - U_w| ~ rho_i h / (rho_w C_w t) = 2.06e-3 |U_w| after
        # 2 days (measured 2.10e-3, the Coriolis turning of the approach adds the rest); 1.5
        # times the estimate leaves room for that. A tilt of the wrong sign leaves 26-31 %.
        bound = 1.5 * THICKNESS * params.ice_density / (
            params.water_density * params.water_drag * days * 86400.0 * np.hypot(U_WATER, V_WATER))
    else:
        # the drag time rho_i h / (rho_w C_w |V - U_w|) is under 7 min here, so after 2 days
        # the steady balance, a fixed point of each update, is reached to the mEVP stopping
        # tolerance (measured <= 2.3e-10; free drift 1.3e-16). A tilt of the wrong sign moves V
        # by 6-9 % of |U_w|.
        bound = 1e-6
    assert error.max() < bound, (error, state.u, state.v, ue, ve)
