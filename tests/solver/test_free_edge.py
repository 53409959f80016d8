"""The viscous-plastic stress at a traction-free edge (docs/solver.md, "Free edges").

At an edge sigma_nn = 0. On Hibler's ellipse the plastic state with one principal
stress 0 has the other at -2P/(1 + e^2), and the normal flow rule gives it the strain
rates with divergence / maximum shear rate = 3/8 (e = 2): the dilation that makes a free
viscous-plastic patch spread as it shears (docs/seed-case.md, item 3).
"""
import math

import pytest

from solver.rheology.viscous_plastic import viscous_plastic_stress

E = 2.0
P = 3000.0          # N/m, the seed patch's interior strength
DELTA_MIN = 2e-9    # 1/s


def _principal(s11, s22, s12):
    mean = 0.5 * (s11 + s22)
    radius = math.hypot(0.5 * (s11 - s22), s12)
    return mean + radius, mean - radius


@pytest.mark.parametrize("angle_deg", [0.0, 30.0, 90.0])
@pytest.mark.parametrize("shear_rate", [1e-7, 1e-5])
def test_edge_state_dilates_at_three_eighths_of_the_shear(angle_deg, shear_rate):
    # principal strain rates e1 > e2 with e1 + e2 = (3/8) (e1 - e2), rotated by angle_deg
    divergence = 0.375 * shear_rate
    e1 = 0.5 * (divergence + shear_rate)
    e2 = 0.5 * (divergence - shear_rate)
    c, s = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
    e11 = e1 * c * c + e2 * s * s
    e22 = e1 * s * s + e2 * c * c
    e12 = (e1 - e2) * c * s
    s11, s22, s12, _ = viscous_plastic_stress(e11, e12, e12, e22, P, E ** -2, DELTA_MIN, True)
    high, low = _principal(s11, s22, s12)
    # plastic (Delta >= 1e-7 >> Delta_min): the stress is on the ellipse exactly, so only
    # rounding remains (P ~ 3e3 N/m, float64 with fastmath: ~1e-12 N/m)
    assert high == pytest.approx(0.0, abs=1e-9 * P)
    assert low == pytest.approx(-2.0 * P / (1.0 + E ** 2), rel=1e-12)


def test_free_edge_state_is_on_the_divergent_side_of_the_ellipse():
    # pure shear (no divergence) gives the ellipse's centre, mean stress -P/2; the edge
    # state's mean stress -P/(1 + e^2) = -0.2 P lies above it, where flow is divergent
    s11, s22, s12, _ = viscous_plastic_stress(1e-6, 0.0, 0.0, -1e-6, P, E ** -2, DELTA_MIN, True)
    # Delta ~ 1e-6 >> Delta_min: plastic, on the ellipse exactly; rel 1e-12 leaves float64 (fastmath) rounding
    assert 0.5 * (s11 + s22) == pytest.approx(-0.5 * P, rel=1e-12)
    divergence = 0.375 * 2e-6
    s11, s22, s12, _ = viscous_plastic_stress(1e-6 + divergence / 2, 0.0, 0.0, -1e-6 + divergence / 2,
                                              P, E ** -2, DELTA_MIN, True)
    # plastic too (Delta ~ 1e-6): rounding only, as above
    assert 0.5 * (s11 + s22) == pytest.approx(-P / (1.0 + E ** 2), rel=1e-12)
