"""The dynamics forcing's rotation onto the projected axes (forecast.simulation)."""
from __future__ import annotations

import numpy as np

from forecast.simulation import ForecastModel, _rotate_onto_axes, rotate


def test_fused_rotation_equals_numpy_to_the_last_bit():
    rng = np.random.default_rng(3)
    n = 257
    alive = rng.random(n) > 0.3
    m = int(alive.sum())
    angle = rng.uniform(-0.4, 0.4, m)
    pairs = [(rng.normal(0, 10, m), rng.normal(0, 10, m)) for _ in range(3)]
    out = np.full((6, n), np.nan)
    _rotate_onto_axes(alive, np.cos(angle), np.sin(angle), *(a for pair in pairs for a in pair), out)
    for p, (east, north) in enumerate(pairs):
        ux, vy = rotate(east, north, angle)
        np.testing.assert_array_equal(out[2 * p, alive], ux)
        np.testing.assert_array_equal(out[2 * p + 1, alive], vy)
    np.testing.assert_array_equal(out[:, ~alive], 0.0)


class _Environment:
    """Uniform wind (east 3, north 4 m/s) and current, rate proportional to longitude."""

    def sample(self, names, when, lon, lat):
        return {names[0]: np.full(lon.shape, 3.0), names[1]: np.full(lon.shape, 4.0)}

    def water_velocity(self, when, lon, lat):
        return np.full(lon.shape, 0.5), np.zeros(lon.shape), lon * 1e-6, lat * 1e-6


class _State:
    def __init__(self, alive):
        self.alive = alive
        self.n = alive.size


def test_dynamics_forcing_rotates_the_alive_particles_and_zeroes_the_rest():
    alive = np.array([True, False, True, True])
    model = ForecastModel.__new__(ForecastModel)
    model.state, model.environment, model.ssh_tilt, model._trig = _State(alive), _Environment(), False, None
    lon, lat = np.array([121.0, 121.1, 121.2, 121.3]), np.array([40.0, 40.1, 40.2, 40.3])
    angle = np.array([0.0, 0.2, np.pi / 2, -np.pi / 2])
    forcing = model.dynamics_forcing(np.datetime64("1999-02-08T06:00"), lon, lat, angle)
    # wind (3, 4) turned by 0, +90 and -90 degrees: cos(pi/2) is 6e-17, hence the 1e-15
    np.testing.assert_allclose(forcing.u_air, [3.0, 0.0, -4.0, 4.0], atol=1e-15)
    np.testing.assert_allclose(forcing.v_air, [4.0, 0.0, 3.0, -3.0], atol=1e-15)
    np.testing.assert_allclose(forcing.v_water, [0.0, 0.0, 0.5, -0.5], atol=1e-15)
    assert forcing.dudt_water[1] == 0.0 and forcing.dudt_water[0] == 121.0e-6
    alive[2] = False                      # a particle retires: the kept cos/sin are not reused
    forcing = model.dynamics_forcing(np.datetime64("1999-02-08T06:01"), lon, lat, angle)
    # 1e-15 as above: cos(-pi/2) is 6e-17
    np.testing.assert_allclose(forcing.u_air, [3.0, 0.0, 0.0, 4.0], atol=1e-15)
