"""Kernels integrate to one and neighbour lists match a brute-force search."""
import numpy as np
import pytest

from solver.kernels import GAUSSIAN, WENDLAND, kernel_gradient_factor, kernel_value
from solver.neighbours import build_neighbours


@pytest.mark.parametrize("kind, expected", [(GAUSSIAN, 1.0 - np.exp(-9.0)), (WENDLAND, 1.0)])
def test_kernel_normalisation(kind, expected):
    """Polar quadrature of W over its support: 1 (Wendland) or 1 - e^-9 (Gaussian at 3 l)."""
    l = 700.0
    r = np.linspace(0.0, 3.0 * l, 200001)
    w = np.array([kernel_value(ri * ri, l, kind) for ri in r])
    integral = np.trapezoid(2 * np.pi * r * w, r)
    assert abs(integral - expected) < 1e-8  # trapezoid error with 2e5 intervals is ~1e-10


@pytest.mark.parametrize("kind", [GAUSSIAN, WENDLAND])
def test_kernel_gradient_matches_finite_difference(kind):
    l = 1000.0
    for r in (100.0, 800.0, 1500.0):
        h = 1e-3
        dwdr = (kernel_value((r + h) ** 2, l, kind) - kernel_value((r - h) ** 2, l, kind)) / (2 * h)
        analytic = kernel_gradient_factor(r * r, l, kind) * r  # grad = F (x_k - x_j), |.| = F r
        assert abs(dwdr - analytic) <= 1e-6 * abs(analytic)  # central difference, h^2 error ~1e-12


@pytest.mark.parametrize("kind, support", [(GAUSSIAN, 3.0), (WENDLAND, 2.0)])
def test_neighbours_match_brute_force_with_variable_smoothing(kind, support):
    rng = np.random.default_rng(1)
    n = 600
    x = rng.uniform(0, 30000, n)
    y = rng.uniform(0, 20000, n)
    l = rng.uniform(500, 2000, n)
    n_query = 450  # the rest act as sources only (like mirror ghosts)
    offsets, neighbours = build_neighbours(x, y, l, n_query, kind)
    for k in range(n_query):
        r = np.hypot(x[k] - x, y[k] - y)
        expected = set(np.flatnonzero((r < support * 0.5 * (l[k] + l)) & (np.arange(n) != k)))
        got = set(neighbours[offsets[k]:offsets[k + 1]].tolist())
        assert got == expected


@pytest.mark.parametrize("kind, support", [(GAUSSIAN, 3.0), (WENDLAND, 2.0)])
def test_neighbours_match_brute_force_with_a_few_large_smoothing_lengths(kind, support):
    """The two-grid search (some l above twice the median, as at a diverging edge where
    l grows to 4 l0): every pair within s l_kj is found, from both sides."""
    rng = np.random.default_rng(2)
    n = 900
    x = rng.uniform(0, 60000, n)
    y = rng.uniform(0, 40000, n)
    l = rng.uniform(800, 1200, n)
    edge = x > 52000.0
    l[edge] = rng.uniform(2500, 4800, np.count_nonzero(edge))   # large, clustered at one side
    l[5] = 6000.0                                                 # and one far inside
    n_query = 800
    offsets, neighbours = build_neighbours(x, y, l, n_query, kind)
    assert l.max() > 2 * np.median(l)
    for k in range(n_query):
        r = np.hypot(x[k] - x, y[k] - y)
        expected = set(np.flatnonzero((r < support * 0.5 * (l[k] + l)) & (np.arange(n) != k)))
        got = neighbours[offsets[k]:offsets[k + 1]].tolist()
        assert len(got) == len(set(got)) and set(got) == expected, k
