"""The small-set step's shortcuts give what the general code gives, to the last bit:
positions kept while the particles have not moved, the adaptive step's deformation rate
in one compiled pass, and the dynamics forcing sampled in one compiled pass."""
from __future__ import annotations

import numpy as np
import pytest

from forecast.timestep import ADAPTIVE, AdaptiveSteps


def _book(stepper):
    from forecast.simulation import Bookkeeping

    book = Bookkeeping()
    book.skips[ADAPTIVE] = stepper.describe()
    return book


@pytest.mark.parametrize("seed", range(6))
def test_masked_deformation_rate_equals_the_numpy_one(seed):
    rng = np.random.default_rng(seed)
    n = 97
    alive = rng.random(n) < 0.8
    a0 = rng.random(n)
    h0 = rng.random(n) * 2.0
    a0[:5] = (0.0, 0.01, 0.05, np.nan, 1.0)
    h0[5:10] = (0.0, 0.001, 0.01, np.inf, np.nan)
    a1 = a0 * (1.0 + 0.01 * rng.standard_normal(n))
    h1 = h0 + 0.001 * rng.standard_normal(n)
    a1[10:13] = (np.nan, np.inf, -np.inf)
    if seed == 5:              # nothing finite
        a1[:] = np.nan
    stepper = AdaptiveSteps(10, 0.25, 0.04, 0.0, 60.0)
    plain, masked = _book(stepper), _book(stepper)
    for k in (1, 3):
        stepper.after(plain, k, 1, (a0[alive], h0[alive]), (a1[alive], h1[alive]))
        stepper.after_masked(masked, k, 1, alive, a0.copy(), h0.copy(), a1, h1)
        assert plain.skips[ADAPTIVE] == masked.skips[ADAPTIVE]
    none = np.zeros(n, bool)
    stepper.after(plain, 2, 1, (a0[none], h0[none]), (a1[none], h1[none]))
    stepper.after_masked(masked, 2, 1, none, a0, h0, a1, h1)
    assert plain.skips[ADAPTIVE] == masked.skips[ADAPTIVE]


@pytest.fixture(scope="module")
def seed_model():
    from forecast.bench.seed_step import warm_seed_model

    _, _, state, model, dt = warm_seed_model(warm_up_steps=3)
    return state, model, dt


def test_positions_are_kept_only_while_the_particles_stay(seed_model):
    state, model, _ = seed_model
    projection = model.projection
    lon, lat, angle = model.positions(rotation=True)
    ref = projection.geographic(state.x, state.y, True)
    for got, want in zip((lon, lat, angle), ref):
        np.testing.assert_array_equal(got, want)
    again = model.positions()
    assert again[0] is lon and again[1] is lat
    x = state.x.copy()
    state.x[3] += 1.0
    try:
        moved = model.positions()
        np.testing.assert_array_equal(moved[0], projection.geographic(state.x, state.y)[0])
        assert moved[0][3] != lon[3]
        moved_rot = model.positions(rotation=True)
        np.testing.assert_array_equal(moved_rot[2], projection.geographic(state.x, state.y, True)[2])
    finally:
        state.x[...] = x
    back = model.positions(rotation=True)
    for got, want in zip(back, ref):
        np.testing.assert_array_equal(got, want)


def test_fused_wind_and_water_equal_the_readers(seed_model):
    """Environment.wind_and_water against sample + water_velocity over 30 h of times, at
    the seed's particles moved about (some retired, one at a non-finite position)."""
    from forecast.simulation import WIND

    state, model, _ = seed_model
    env = model.environment
    rng = np.random.default_rng(1)
    lon0, lat0 = model.positions()
    for trial in range(40):
        lon = lon0 + rng.normal(0.0, 0.05, lon0.size)
        lat = lat0 + rng.normal(0.0, 0.05, lat0.size)
        alive = rng.random(lon.size) < 0.9
        if trial == 3:
            lon[alive.nonzero()[0][0]] = np.nan
        when = model.time_at(rng.uniform(0.0, 30 * 3600.0))
        fused = env.wind_and_water(when, lon, lat, alive)
        assert fused is not None
        wind = env.sample(WIND, when, lon[alive], lat[alive])
        water = env.water_velocity(when, lon[alive], lat[alive])
        want = np.stack([wind[WIND[0]], wind[WIND[1]], *water])
        np.testing.assert_array_equal(fused, want)
        assert np.array_equal(fused.view(np.int64), want.view(np.int64)) or trial == 3  # signed zeros too
    assert env.wind_and_water(when, lon0[:1], lat0[:1]) is None      # one point: numpy's pairwise path


def test_dynamics_forcing_fused_equals_the_general_path(seed_model):
    state, model, dt = seed_model
    lon, lat, angle = model.positions(rotation=True)
    env = model.environment
    for k in range(5):
        when = model.time_at((k + 0.5) * 997.0)
        fused = model.dynamics_forcing(when, lon, lat, angle)
        plan = env._wind_water_plan
        env._wind_water_plan = False
        try:
            general = model.dynamics_forcing(when, lon, lat, angle)
        finally:
            env._wind_water_plan = plan
        for name in ("u_air", "v_air", "u_water", "v_water", "dudt_water", "dvdt_water"):
            a, b = getattr(fused, name), getattr(general, name)
            assert np.array_equal(a.view(np.int64), b.view(np.int64)), name


def test_largest_speed_rate_equals_numpy():
    from forecast.timestep import _largest_speed_rate

    rng = np.random.default_rng(3)
    for trial in range(50):
        n = int(rng.integers(1, 300))
        u = rng.standard_normal(n) * 10.0 ** rng.uniform(-8, 1, n)
        v = rng.standard_normal(n) * 10.0 ** rng.uniform(-8, 1, n)
        l = rng.uniform(100.0, 5000.0, n)
        alive = rng.random(n) < 0.7
        alive[int(rng.integers(n))] = True
        if trial == 7:
            u[alive.nonzero()[0][-1]] = np.nan
        if trial == 8:
            v[alive.nonzero()[0][0]] = np.inf
        want = float(np.max(np.hypot(u[alive], v[alive]) / l[alive]))
        got = float(_largest_speed_rate(alive, u, v, l))
        assert (np.isnan(want) and np.isnan(got)) or got == want
    big = rng.standard_normal(100_000)
    rates = np.hypot(big, big[::-1]) / 3.0
    got = np.array([_largest_speed_rate(np.ones(1, bool), big[i:i + 1], big[::-1][i:i + 1], np.full(1, 3.0))
                    for i in range(0, 100_000, 97)])
    np.testing.assert_array_equal(got, rates[::97])
