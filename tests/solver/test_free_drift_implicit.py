"""The free-drift step with the water-drag speed at the new velocity
(solver.momentum.free_drift_velocity): a fixed point of the semi-implicit update, and
the steady free drift reached in one long step on thin ice."""
import math

import numpy as np
from numba import njit

from solver.momentum import FREE_DRIFT_FASTMATH, free_drift_velocity, semi_implicit_velocity

WATER = 1026.0 * 5.5e-3 / 900.0          # rho_w C_w / rho_i
TURN = math.radians(25.0)
COS, SIN = math.cos(TURN), math.sin(TURN)


@njit(fastmath=FREE_DRIFT_FASTMATH)
def _implicit(un, vn, bx, by, uw, vw, h, f, dt):
    return free_drift_velocity(un, vn, bx, by, uw, vw, WATER, h, f, COS, SIN, dt)


@njit
def _lagged(up, vp, un, vn, bx, by, uw, vw, h, f, dt):
    return semi_implicit_velocity(up, vp, un, vn, un, vn, 0.0, 0.0, bx, by, uw, vw, WATER, h, f, COS, SIN,
                                  0.0, 1.0, dt)


def test_new_velocity_is_a_fixed_point_of_the_lagged_update():
    """Putting the result's own drag speed into the lagged update returns the result:
    the equation is solved, for thickness 1 cm-5 m and dt 10 s-1 h (drag numbers 1e-3-1e4)."""
    rng = np.random.default_rng(7)
    worst = 0.0
    for _ in range(500):
        un, vn, uw, vw = rng.normal(0.0, 0.3, 4)
        bx, by = rng.normal(0.0, 1e-3, 2)
        h = 10 ** rng.uniform(-2, 0.7)
        dt = 10 ** rng.uniform(1, 3.56)
        u1, v1, change2 = _implicit(un, vn, bx, by, uw, vw, h, 1e-4, dt)
        u2, v2 = _lagged(u1, v1, un, vn, bx, by, uw, vw, h, 1e-4, dt)
        worst = max(worst, math.hypot(u2 - u1, v2 - v1) / (math.hypot(u1, v1) + 1e-3))
        assert change2 < 1e-20
    # 1e-13: a few hundred ulp of the velocities; a lagged solve off by one Picard pass is >1e-3
    assert worst < 1e-13


def test_one_long_step_on_thin_ice_reaches_steady_free_drift():
    """Steady free drift in still water, no Coriolis: tau_a = rho_w C_w |V| R(theta) V, so
    |V| = sqrt(rho_a C_a / (rho_w C_w)) |U_a| and V is turned from the wind by -theta.
    One 3600 s step from rest of 1 cm ice (drag number q s = dt rho_w C_w |V| / (rho_i h)
    ~ 750) lands on it. With the drag speed lagged at V^n = 0 the same step gave
    dt tau_a / M = 250 m/s (and the stability matrix's 1 cm, 40 m/s, dt 3600 s cell stayed at
    0.011 m/s against 0.665 with two lagged passes)."""
    air = 1.3 * 1.2e-3 / 900.0          # rho_a C_a / rho_i
    wind = 20.0
    h = 0.01
    bx = air * wind * wind / h
    u, v, _ = _implicit(0.0, 0.0, bx, 0.0, 0.0, 0.0, h, 0.0, 3600.0)
    speed = math.sqrt(air / WATER) * wind
    # the step solves V'/dt + q' |V'| R V' = b: the V'/dt term (ice accelerated from rest)
    # makes |V'| smaller than steady by cos(theta) / (2 q s) = 6e-4 relative; 2e-3 allows it
    assert abs(math.hypot(u, v) / speed - 1.0) < 2e-3
    # the same term turns V' by about sin(theta) / (2 q s) rad = 0.02 degrees
    assert abs(math.degrees(math.atan2(v, u)) + 25.0) < 0.1
