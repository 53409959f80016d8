"""Neighbour lists against an all-pairs search on adversarial sets.

The search's rule (solver/neighbours.py): j != k is a neighbour of query k when
fl(dx^2 + dy^2) < fl(r^2), r = s (0.5 (l_k + l_j)), s = 3 (Gaussian, truncated at 3 l)
or 2 (Wendland C2), strictly less, in float64 and in that order of operations. The
all-pairs reference below does the same operations in numpy, so the comparison is
exact: a pair exactly on the radius is out, the largest float just inside it is in.
The sets put points on cell edges (the grid starts at the smallest coordinate and its
cells are s max(l) wide, or s l_split on the small-l grid of the two-grid scan), put
pairs at the last float inside the radius across those edges, use negative and
polar-stereographic-sized coordinates, duplicates, a few very large l, and 0 and 1
points. The parallel build and its serial twin (solver/small_sets.py) are both checked.
"""
import numpy as np
import pytest

from solver.kernels import GAUSSIAN, SUPPORT, WENDLAND
from solver.neighbours import ROW_CAP, build_neighbours, build_neighbours_one_pass, split_length
from solver.small_sets import build_neighbours_serial


def one_pass(x, y, l, n_query, kind):
    """``build_neighbours_one_pass`` with its row scratch, into a buffer too short to hold
    the lists (a new one is made)."""
    rows = np.empty(max(n_query, 1) * ROW_CAP, np.int32)
    offsets, buffer, n_pairs = build_neighbours_one_pass(x, y, l, n_query, kind, rows, np.zeros(0, np.int32))
    return offsets, buffer[:n_pairs]


BUILDS = pytest.mark.parametrize("build", [build_neighbours, build_neighbours_serial, one_pass],
                                 ids=["parallel", "serial", "one-pass"])
KINDS = pytest.mark.parametrize("kind", [GAUSSIAN, WENDLAND], ids=["gaussian", "wendland"])


def brute_pairs(x, y, l, n_query, kind):
    """All (k, j) with k < n_query, j != k and fl(dx dx + dy dy) < fl(r r), r = s (0.5 (l_k + l_j))."""
    dx = x[:n_query, None] - x[None, :]
    dy = y[:n_query, None] - y[None, :]
    radius = SUPPORT[kind] * (0.5 * (l[:n_query, None] + l[None, :]))
    inside = dx * dx + dy * dy < radius * radius
    inside[np.arange(n_query), np.arange(n_query)] = False
    return set(zip(*(a.tolist() for a in np.nonzero(inside))))


def search_pairs(build, x, y, l, n_query, kind):
    """The (k, j) pairs of a build's lists, after checking the CSR layout (no repeats, no self)."""
    offsets, neighbours = build(x, y, l, n_query, kind)
    assert offsets.shape == (n_query + 1,) and offsets[0] == 0 and offsets[-1] == neighbours.size
    assert np.all(np.diff(offsets) >= 0)
    pairs = set()
    for k in range(n_query):
        row = neighbours[offsets[k]:offsets[k + 1]].tolist()
        assert len(row) == len(set(row)) and k not in row, k
        pairs.update((k, j) for j in row)
    return pairs


def pair_radius(la, lb, kind):
    return SUPPORT[kind] * (0.5 * (la + lb))


def just_inside(xk, radius, direction):
    """The float farthest from xk along ``direction`` (+1 or -1) still inside the radius:
    fl((x - xk)^2) < fl(radius^2), and the next float beyond it is not."""
    x = xk + direction * radius
    while (x - xk) * (x - xk) >= radius * radius:
        x = np.nextafter(x, xk)
    beyond = np.nextafter(x, direction * np.inf)
    assert (beyond - xk) * (beyond - xk) >= radius * radius  # the pair sits right at the radius
    return float(x)


def axis_pairs(a0, size, radius, edges, steps):
    """(a_k, a_j) on one axis: a_k a few floats either side of a cell edge a0 + c size,
    a_j the last float inside ``radius`` from it, to the right and to the left."""
    pairs = []
    for c in edges:
        edge = a0 + c * size
        for step in steps:
            ak = edge
            for _ in range(abs(step)):
                ak = np.nextafter(ak, np.sign(step) * np.inf)
            ak = float(ak)
            pairs += [(ak, just_inside(ak, radius, 1.0)), (ak, just_inside(ak, radius, -1.0))]
    return pairs


def edge_pairs(x0, y0, size, radius, edges, steps):
    """``axis_pairs`` along x (on rows at the edges y0 + r size) and along y (on columns
    at x0 + r size), as coordinate arrays."""
    xs, ys = [], []
    along_x = axis_pairs(x0, size, radius, edges, steps)
    along_y = axis_pairs(y0, size, radius, edges, steps)
    for i, ((xk, xj), (yk, yj)) in enumerate(zip(along_x, along_y)):
        row = y0 + edges[i % len(edges)] * size
        column = x0 + edges[(i // 2) % len(edges)] * size
        xs += [xk, xj, column, column]
        ys += [row, row, yk, yj]
    return np.array(xs), np.array(ys)


def lattice(x0, y0, spacing, n):
    gx, gy = np.meshgrid(x0 + np.arange(n) * spacing, y0 + np.arange(n) * spacing)
    return gx.ravel(), gy.ravel()


ORIGINS = [(-12345.678, -777.7), (0.0, 0.0), (3.3e6, 1.9e6), (-2.7e6, 4.1e6)]
LENGTHS = [1234.567, 1000.0 / 3.0, 700.0]


@BUILDS
@KINDS
@pytest.mark.parametrize("x0, y0", ORIGINS)
def test_one_grid_finds_the_last_pair_inside_the_radius_across_cell_edges(build, kind, x0, y0):
    """Equal l, so the cells are exactly the pair radius wide: no slack for rounding."""
    for l0 in LENGTHS:
        size = SUPPORT[kind] * l0
        ax, ay = lattice(x0, y0, size, 9)            # fixes the grid origin; points on the edges
        px, py = edge_pairs(x0, y0, size, pair_radius(l0, l0, kind), list(range(2, 7)), range(-3, 4))
        x = np.concatenate([ax, px])
        y = np.concatenate([ay, py])
        l = np.full(x.size, l0)
        assert x.min() == x0 and y.min() == y0 and l.max() <= split_length(l)   # one grid, origin at x0, y0
        assert search_pairs(build, x, y, l, x.size, kind) == brute_pairs(x, y, l, x.size, kind), l0


def test_one_grid_regression_pair_two_cells_apart():
    """The pair that the 3 x 3 scan missed: 3703.700999999999 m apart with a radius of
    3703.701 m, but (x - xmin) / size rounds to 2.9999999999999996 and 4.0."""
    kind = GAUSSIAN
    l0 = 1234.567
    ax, ay = lattice(-12345.678, 1.9e6, SUPPORT[kind] * l0, 7)
    x = np.concatenate([ax, [-1234.575, 2469.1259999999993]])
    y = np.concatenate([ay, [1909259.2525, 1909259.2525]])
    l = np.full(x.size, l0)
    n = x.size
    assert (n - 2, n - 1) in brute_pairs(x, y, l, n, kind)
    for b in (build_neighbours, build_neighbours_serial):
        assert search_pairs(b, x, y, l, n, kind) == brute_pairs(x, y, l, n, kind)


@BUILDS
@KINDS
@pytest.mark.parametrize("x0, y0", ORIGINS)
def test_two_grids_find_the_last_pair_inside_the_radius_across_cell_edges(build, kind, x0, y0):
    """Small-l pairs with l = l_split exactly (cells of the small grid exactly the pair
    radius wide) and large-l pairs with l = max l (the same on the large grid)."""
    for l0 in LENGTHS:
        size_s = SUPPORT[kind] * l0
        fx, fy = lattice(x0, y0, 0.5 * size_s, 17)                        # l0 / 2: the median
        px, py = edge_pairs(x0, y0, size_s, pair_radius(l0, l0, kind), list(range(2, 7)), range(-2, 3))
        l_big = 4.0 * l0
        size_b = SUPPORT[kind] * l_big
        bx, by = lattice(x0, y0, size_b, 4)                               # large grid's origin at x0, y0
        qx, qy = edge_pairs(x0, y0, size_b, pair_radius(l_big, l_big, kind), [2], [-1, 0, 1])
        x = np.concatenate([fx, px, bx, qx])
        y = np.concatenate([fy, py, by, qy])
        l = np.concatenate([np.full(fx.size, 0.5 * l0), np.full(px.size, l0), np.full(bx.size + qx.size, l_big)])
        assert split_length(l) == l0 and l.max() > split_length(l)      # two grids, pairs at l_split
        assert np.count_nonzero(l > l0) < 0.2 * l.size                   # a few large ones
        for n_query in (x.size, fx.size + px.size):                      # all, and the large as sources only
            assert search_pairs(build, x, y, l, n_query, kind) == brute_pairs(x, y, l, n_query, kind), (l0, n_query)


@BUILDS
@KINDS
def test_pair_exactly_on_the_radius_is_out_and_just_inside_is_in(build, kind):
    """Radius 1920 m (l = 640 m Gaussian, 960 m Wendland), coordinates multiples of 2^-6,
    so every distance below is exact: a lattice of spacing 1920 m on the cell edges (from
    negative coordinates) has no pairs, nor have points (1152, 1536) or (-1152, 1536) m
    apart (3-4-5 diagonals, exactly on the radius), and a lattice of spacing 1920 - 1/64 m gives 4 neighbours
    to each interior point (its diagonal, 1.41 spacing, is outside)."""
    l0 = 640.0 if kind == GAUSSIAN else 960.0
    radius = 1920.0
    assert pair_radius(l0, l0, kind) == radius
    x, y = lattice(-5 * radius, -3 * radius, radius, 8)
    l = np.full(x.size, l0)
    assert search_pairs(build, x, y, l, x.size, kind) == set() == brute_pairs(x, y, l, x.size, kind)
    x, y = lattice(-5 * radius, -3 * radius, 4 * radius, 4)       # 3-4-5 diagonals, far apart
    x = np.concatenate([x, x + 1152.0, x - 1152.0])
    y = np.concatenate([y, y + 1536.0, y + 1536.0])
    l = np.full(x.size, l0)
    assert search_pairs(build, x, y, l, x.size, kind) == set() == brute_pairs(x, y, l, x.size, kind)
    x, y = lattice(-5 * radius, -3 * radius, radius - 1.0 / 64.0, 8)
    l = np.full(x.size, l0)
    offsets, _ = build(x, y, l, x.size, kind)
    counts = np.diff(offsets).reshape(8, 8)
    assert np.all(counts[1:-1, 1:-1] == 4) and counts[0, 0] == 2
    assert search_pairs(build, x, y, l, x.size, kind) == brute_pairs(x, y, l, x.size, kind)


@BUILDS
@KINDS
def test_duplicates_and_tiny_sets(build, kind):
    """Coincident points are neighbours of each other (distance 0), never of themselves;
    0 points, 0 queries and 1 point give empty lists."""
    x = np.array([-3.5, -3.5, -3.5, 10.0, 10.0, 2.0e6])
    y = np.array([1.25, 1.25, 1.25, -8.0, -8.0, 2.0e6])
    l = np.array([1.0, 1.0, 1.0, 2.0, 2.0, 1.0])
    pairs = search_pairs(build, x, y, l, x.size, kind)
    assert pairs == brute_pairs(x, y, l, x.size, kind)
    assert {(0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1), (3, 4), (4, 3)} <= pairs
    assert not any(k == 5 or j == 5 for k, j in pairs)
    empty = np.zeros(0)
    offsets, neighbours = build(empty, empty, empty, 0, kind)
    assert offsets.tolist() == [0] and neighbours.size == 0
    offsets, neighbours = build(x, y, l, 0, kind)
    assert offsets.tolist() == [0] and neighbours.size == 0
    offsets, neighbours = build(x[:1], y[:1], l[:1], 1, kind)
    assert offsets.tolist() == [0, 0] and neighbours.size == 0


@BUILDS
@KINDS
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_sets_with_variable_and_a_few_very_large_lengths(build, kind, seed):
    """Variable l (pairs use (l_k + l_j) / 2, so the lists are symmetric), negative and
    large coordinates, duplicated points, and a few l up to 40 times the median (the
    two-grid scan) or none (the one-grid scan)."""
    rng = np.random.default_rng(seed)
    n = 700
    x0 = rng.choice([-3.1e6, -20000.0, 4.4e6])
    x = x0 + rng.uniform(-30000.0, 30000.0, n)
    y = -x0 + rng.uniform(-20000.0, 20000.0, n)
    x[600:650] = x[:50]                           # duplicates
    y[600:650] = y[:50]
    l = rng.uniform(500.0, 1000.0, n)
    for large in (False, True):
        if large:
            l[rng.choice(n, 8, replace=False)] = rng.uniform(3000.0, 40000.0, 8)
        assert (l.max() > split_length(l)) == large
        for n_query in (n, 500):
            pairs = search_pairs(build, x, y, l, n_query, kind)
            assert pairs == brute_pairs(x, y, l, n_query, kind), (large, n_query)
            assert all((j, k) in pairs for k, j in pairs if j < n_query)   # symmetric


@KINDS
@pytest.mark.parametrize("spread", [1.0, 3.0])
def test_one_pass_lists_are_the_two_pass_lists_to_the_entry(kind, spread):
    """The one-pass search writes the same lists in the same order as ``build_neighbours``
    (the pair sums depend on it), also where rows overflow ROW_CAP (a dense cluster),
    with ghosts that only serve as sources, into a kept buffer long enough for them,
    and, with the row scratch too short or l spread over two grids, by falling back."""
    rng = np.random.default_rng(7)
    n = 3000
    x = rng.uniform(0.0, 40e3, n)
    y = rng.uniform(0.0, 30e3, n)
    x[:400] = rng.normal(20e3, 600.0, 400)    # dense: more than ROW_CAP neighbours each
    y[:400] = rng.normal(15e3, 600.0, 400)
    l = 1000.0 * rng.uniform(1.0, spread, n)
    n_query = 2600
    ref_offsets, ref_neighbours = build_neighbours(x, y, l, n_query, kind)
    assert np.diff(ref_offsets).max() > ROW_CAP
    kept = np.full(ref_neighbours.size + 50, -1, np.int32)
    for rows, out in ((np.empty(n_query * ROW_CAP, np.int32), kept),
                      (np.empty(n_query * ROW_CAP, np.int32), np.zeros(0, np.int32)),
                      (np.empty(n_query * ROW_CAP - 1, np.int32), kept)):
        offsets, buffer, n_pairs = build_neighbours_one_pass(x, y, l, n_query, kind, rows, out)
        assert np.array_equal(offsets, ref_offsets)
        assert n_pairs == ref_neighbours.size and np.array_equal(buffer[:n_pairs], ref_neighbours)
    offsets, buffer, n_pairs = build_neighbours_one_pass(x, y, l, n_query, kind,
                                                         np.empty(n_query * ROW_CAP, np.int32), kept)
    if spread == 1.0:
        assert buffer is kept or np.shares_memory(buffer, kept)
