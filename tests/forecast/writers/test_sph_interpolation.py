"""SPH interpolation onto the output grid and at points, against analytic answers."""
from __future__ import annotations

import numpy as np
import pytest

from forecast.projection import LocalProjection
from forecast.writers.sph_interpolation import OutputGrid, grid_particles, sample_particles

BBOX = (121.0, 40.0, 122.5, 41.0)
RHO = 900.0


def lattice(spacing: float, half_width: float, projection):
    xs = np.arange(-half_width, half_width + 1.0, spacing)
    x, y = (a.ravel() for a in np.meshgrid(xs, xs))
    lon, lat = projection.inverse(x, y)
    return x, y, lon, lat


@pytest.mark.parametrize("kernel, ratio", [("gaussian", 1.0), ("wendland", 2.0)])
def test_uniform_lattice_reproduces_uniform_ice(kernel, ratio):
    """Particles of mass rho hbar d^2 on a lattice of spacing d stand for uniform ice of
    mean thickness hbar: the SPH sum at interior points is hbar to the kernel's
    lattice-summation error. Gaussian at l = d: exp(-pi^2 l^2/d^2) ~ 5e-5 plus the 3l
    truncation 1.2e-4; Wendland C2 needs l = 2d (support 4d) for 1.2e-3 (at l = d it
    is 4e-2). 3e-3 bounds both."""
    projection = LocalProjection.for_bbox(BBOX)
    d, hbar, h = 1000.0, 0.3, 0.4
    x, y, lon, lat = lattice(d, 20e3, projection)
    n = x.size
    out = sample_particles(np.array([0.0, 300.0, -2500.0]), np.array([0.0, 700.0, 1200.0]), x, y, np.full(n, ratio * d),
                           np.full(n, RHO * hbar * d * d), np.full(n, h), np.full(n, 0.2), np.full(n, -0.1),
                           np.ones(n, bool), RHO, kernel)
    # 3e-3: the kernels' lattice-summation error bound of the docstring
    assert np.allclose(out["mean_thickness"], hbar, rtol=3e-3)
    assert np.allclose(out["concentration"], hbar / h, rtol=3e-3)
    assert np.allclose(out["floe_thickness"], h, rtol=1e-12), "mass-weighted mean of a constant is exact"
    assert np.allclose(out["u_east"], 0.2) and np.allclose(out["v_north"], -0.1)


def test_ridging_rule_caps_concentration():
    """hbar > h: A = 1 and the gridded floe thickness is raised to hbar (PHYSICS.md section 1)."""
    projection = LocalProjection.for_bbox(BBOX)
    d = 1000.0
    x, y, lon, lat = lattice(d, 10e3, projection)
    n = x.size
    out = sample_particles(np.zeros(1), np.zeros(1), x, y, np.full(n, d), np.full(n, RHO * 0.5 * d * d),
                           np.full(n, 0.3), np.zeros(n), np.zeros(n), np.ones(n, bool), RHO)
    assert out["concentration"][0] == 1.0
    # exact: the rule is fmax(h, hbar), which returns hbar itself; approx's default rel 1e-6 absorbs nothing
    assert out["floe_thickness"][0] == pytest.approx(out["mean_thickness"][0])


def test_grid_conserves_volume_with_coast_and_edge():
    """Volume is exact to rounding even with land cells and particles at the grid's edge."""
    projection = LocalProjection.for_bbox(BBOX)
    rng = np.random.default_rng(3)
    lon = rng.uniform(BBOX[0], BBOX[2], 400)
    lat = rng.uniform(BBOX[1], BBOX[3], 400)
    x, y = projection.forward(lon, lat)
    grid = OutputGrid.for_bbox(BBOX, 0.02, projection, water_at=lambda lo, la: lo < 122.2)
    mass = rng.uniform(1e8, 1e9, 400)
    alive = lon < 122.2
    out = grid_particles(grid, lon, lat, x, y, rng.uniform(800.0, 3000.0, 400), mass, rng.uniform(0.1, 0.5, 400),
                         np.zeros(400), np.zeros(400), alive, RHO)
    grid_volume = np.sum(out.mean_thickness * grid.cell_area[:, None])
    # relative rounding of ~1e5 float64 additions: 1e-12 is generous
    assert grid_volume == pytest.approx(mass[alive].sum() / RHO, rel=1e-12)
    assert out.volume_error < 1e-12
    assert np.all(out.mean_thickness[~grid.water] == 0.0), "no ice is put on land"
    assert np.all(np.isnan(out.floe_thickness[out.concentration < 1e-3]))


def test_kernel_smaller_than_the_grid_falls_back_to_the_nearest_cell():
    projection = LocalProjection.for_bbox(BBOX)
    grid = OutputGrid.for_bbox(BBOX, 0.1, projection)
    lon, lat = np.array([121.73]), np.array([40.52])
    x, y = projection.forward(lon, lat)
    out = grid_particles(grid, lon, lat, x, y, np.array([50.0]), np.array([1e9]), np.array([0.3]), np.zeros(1),
                         np.zeros(1), np.ones(1, bool), RHO)
    assert np.count_nonzero(out.mean_thickness) == 1
    # one particle into one cell: m / area, then x area / rho, a few ulp of relative error
    assert out.volume_error < 1e-12


def test_cell_areas_sum_to_the_box_area():
    """sum of R^2 dlon (sin lat_n - sin lat_s) over the grid is the box's spherical area, exactly."""
    projection = LocalProjection.for_bbox(BBOX)
    grid = OutputGrid.for_bbox(BBOX, 0.05, projection)
    radius = 6371008.8
    exact = radius ** 2 * np.deg2rad(BBOX[2] - BBOX[0]) * (np.sin(np.deg2rad(BBOX[3])) - np.sin(np.deg2rad(BBOX[1])))
    # rounding of 20 differences of sines at 0.05 deg (cancellation ~1e-13 each): measured 4e-14
    assert grid.cell_area.sum() * grid.lon.size == pytest.approx(exact, rel=1e-12)


def test_serial_and_parallel_kernels_agree(monkeypatch):
    """Below PARALLEL_MIN_PARTICLES the one-thread kernels run; both give the same sums
    (each particle's or point's loop runs in the same order: equal to the last bit)."""
    import forecast.writers.sph_interpolation as si

    projection = LocalProjection.for_bbox(BBOX)
    rng = np.random.default_rng(5)
    lon, lat = rng.uniform(BBOX[0], BBOX[2], 300), rng.uniform(BBOX[1], BBOX[3], 300)
    x, y = projection.forward(lon, lat)
    grid = OutputGrid.for_bbox(BBOX, 0.05, projection)
    args = (x, y, rng.uniform(800.0, 3000.0, 300), rng.uniform(1e8, 1e9, 300), rng.uniform(0.1, 0.5, 300),
            rng.normal(0, 0.2, 300), rng.normal(0, 0.2, 300), np.ones(300, bool))
    results = []
    for threshold in (10 ** 9, 1):          # serial, then parallel
        monkeypatch.setattr(si, "PARALLEL_MIN_PARTICLES", threshold)
        gridded = grid_particles(grid, lon, lat, *args, RHO)
        points = sample_particles(x[:50] + 100.0, y[:50], *args, RHO)
        results.append((gridded.mean_thickness, points["mean_thickness"], points["u_east"]))
    for serial, parallel in zip(*results):
        np.testing.assert_array_equal(serial, parallel)
