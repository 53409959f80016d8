"""Hibler's viscous-plastic stress law (solver.rheology.viscous_plastic.viscous_plastic_stress)
against the invariants of the rheology: the elliptical yield curve, the normal flow rule, and
the replacement-pressure scaling below Delta_min.

With sigma_I = (s11 + s22) / 2, sigma_II = sqrt(((s11 - s22) / 2)^2 + s12^2), the divergence
D = e11 + e22 and the maximum shear S = sqrt((e11 - e22)^2 + 4 e12^2), the yield curve is
F = ((sigma_I + P/2) / (P/2))^2 + (e sigma_II / (P/2))^2 = 1 (Hibler 1979), (sigma_I, D) and
(sigma_II, S) are the conjugate pairs (sigma : eps = sigma_I D + sigma_II S for coaxial tensors),
and the flow rule is normal to the curve: D / S = (dF/dsigma_I) / (dF/dsigma_II).

Tolerances: the law is a few float64 operations compiled with fast math, so its stresses are
correct to a few units in the last place; F and the ratios below are of order 1, so 1e-12
leaves three orders of magnitude for rounding and still fails on any wrong coefficient (a 1e-6
error in e, P or Delta_min moves them by about 1e-6).
"""
from __future__ import annotations

import numpy as np
import pytest

from solver.rheology.viscous_plastic import viscous_plastic_stress

DELTA_MIN = 2e-9


def _strain_rates(n: int, seed: int):
    """Velocity gradients of random orientation and size from 1e-12 to 1e-4 1/s, so that
    Delta spans both sides of Delta_min; the antisymmetric part (rotation) is random too."""
    rng = np.random.default_rng(seed)
    scale = 10.0 ** rng.uniform(-12.0, -4.0, n)
    g = rng.normal(size=(n, 4)) * scale[:, None]
    return g


def _stresses(g, strength, e, cice):
    out = np.array([viscous_plastic_stress(gxx, gxy, gyx, gyy, p, e ** -2, DELTA_MIN, cice)[:3]
                    for (gxx, gxy, gyx, gyy), p in zip(g, strength)])
    return out[:, 0], out[:, 1], out[:, 2]


def _invariants(g, s11, s22, s12, strength, e):
    e11, e22, e12 = g[:, 0], g[:, 3], 0.5 * (g[:, 1] + g[:, 2])
    divergence = e11 + e22
    shear = np.hypot(e11 - e22, 2.0 * e12)
    delta = np.sqrt(divergence ** 2 + (shear / e) ** 2)
    half = 0.5 * strength
    sigma_i = 0.5 * (s11 + s22)
    sigma_ii = np.hypot(0.5 * (s11 - s22), s12)
    f = ((sigma_i + half) / half) ** 2 + (e * sigma_ii / half) ** 2
    return divergence, shear, delta, sigma_i, sigma_ii, f


@pytest.mark.parametrize("e", [2.0, 1.5])
@pytest.mark.parametrize("cice", [True, False])
def test_the_stress_is_on_or_inside_the_yield_ellipse(e, cice):
    g = _strain_rates(4000, 1)
    strength = 10.0 ** np.random.default_rng(2).uniform(2.0, 5.0, len(g))   # 100 N/m to 100 kN/m
    s11, s22, s12 = _stresses(g, strength, e, cice)
    _, _, delta, _, _, f = _invariants(g, s11, s22, s12, strength, e)
    assert np.all(f <= 1.0 + 1e-12)
    plastic = delta >= DELTA_MIN
    assert plastic.sum() > 1000 and (~plastic).sum() > 1000   # both regimes are sampled
    # beyond Delta_min the state is plastic: on the curve, with either replacement pressure
    assert np.max(np.abs(f[plastic] - 1.0)) <= 1e-12
    # below it the ice creeps viscously, strictly inside
    assert np.all(f[~plastic] < 1.0)


@pytest.mark.parametrize("e", [2.0, 1.5])
def test_the_flow_is_normal_to_the_yield_curve(e):
    g = _strain_rates(4000, 3)
    strength = np.full(len(g), 2.75e4)
    s11, s22, s12 = _stresses(g, strength, e, True)
    divergence, shear, delta, sigma_i, sigma_ii, _ = _invariants(g, s11, s22, s12, strength, e)
    # the state lies on the curve of the replacement pressure P_r = P min(Delta, Delta_min) /
    # Delta_min: the curve itself where the ice is plastic, a copy scaled towards the origin
    # where it creeps; the flow is normal to that curve in both regimes
    half = 0.5 * strength * np.minimum(delta, DELTA_MIN) / DELTA_MIN
    # the gradient of F in (sigma_I, sigma_II), up to the common factor 2 / (P/2)^2
    normal = np.stack([(sigma_i + half), e * e * sigma_ii], axis=1)
    flow = np.stack([divergence, shear], axis=1)
    # parallel and pointing the same way: unit vectors agree
    unit_normal = normal / np.linalg.norm(normal, axis=1)[:, None]
    unit_flow = flow / np.linalg.norm(flow, axis=1)[:, None]
    assert np.max(np.abs(unit_normal - unit_flow)) <= 1e-12


def test_below_delta_min_the_cice_stress_is_the_plastic_one_scaled_by_delta():
    """sigma(eps) = (Delta / Delta_min) sigma(eps Delta_min / Delta) for Delta < Delta_min
    with P_r = P Delta / max(Delta, Delta_min): the viscous state is the plastic state of the
    same flow direction, scaled towards the origin (the curve's point of zero stress)."""
    g = _strain_rates(4000, 4)
    strength = np.full(len(g), 1.0e4)
    s11, s22, s12 = _stresses(g, strength, 2.0, True)
    _, _, delta, _, _, _ = _invariants(g, s11, s22, s12, strength, 2.0)
    creep = delta < DELTA_MIN
    factor = DELTA_MIN / delta[creep]
    p11, p22, p12 = _stresses(g[creep] * factor[:, None], strength[creep], 2.0, True)
    ratio = delta[creep] / DELTA_MIN
    for scaled, plastic in ((s11[creep], p11), (s22[creep], p22), (s12[creep], p12)):
        assert np.max(np.abs(scaled - ratio * plastic)) <= 1e-12 * strength[0]
