"""Cell-list neighbour search for SPH with a variable smoothing length.

Particles j are neighbours of particle k when |x_k - x_j| < s l_kj, with the pair
smoothing length l_kj = (l_k + l_j) / 2 (shared PHYSICS.md section 1) and the kernel
support s (3 for the Gaussian, 2 for Wendland C2). The criterion is symmetric in
(k, j), so the lists are symmetric, which the momentum-conserving stress divergence
needs. Cells are at least s * max(l) wide, so a block of 3 x 3 cells (4 wide or tall
where rounding puts an end of the reach on a cell edge) holds every candidate: a query
visits the cells from its coordinates minus to plus its largest pair radius
(``cell_range``), with the cell arithmetic of the sort, so no pair is lost to rounding. The search is O(N) and
runs in parallel over query particles.

The lists are compressed rows (CSR): the neighbours of query particle k are
``neighbours[offsets[k]:offsets[k+1]]``, self excluded. Only the first
``n_query`` particles get lists (the rest, for example mirror ghosts, are
sources only).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .kernels import support_radius


@njit(cache=True)
def _cell_grid(x, y, n, cell_size):
    """Grid origin, cell size and shape covering the points, with at most ~4 n cells."""
    xmin = x[0]
    xmax = x[0]
    ymin = y[0]
    ymax = y[0]
    for i in range(1, n):
        xi = x[i]
        yi = y[i]
        if xi < xmin:
            xmin = xi
        if xi > xmax:
            xmax = xi
        if yi < ymin:
            ymin = yi
        if yi > ymax:
            ymax = yi
    width = max(xmax - xmin, 1.0)
    height = max(ymax - ymin, 1.0)
    # cells wider than the search radius stay correct; this bounds memory for sparse sets
    min_cell = math.sqrt(width * height / (4.0 * n + 16.0))
    size = max(cell_size, min_cell)
    ncx = int(width / size) + 1
    ncy = int(height / size) + 1
    return xmin, ymin, size, ncx, ncy


@njit(cache=True)
def cell_index(v, origin, inv, n_cells):
    """The cell (0 .. n_cells - 1) of coordinate v (m) on an axis of cells 1 / inv wide
    from ``origin``: int((v - origin) inv), clamped to the grid. Non-decreasing in v,
    which the scans rely on (see ``cell_range``); NaN goes to cell 0."""
    u = (v - origin) * inv
    if not u > 0.0:
        return 0
    if u >= n_cells - 1:
        return n_cells - 1
    return int(u)


@njit(cache=True)
def cell_range(v, reach, origin, inv, n_cells):
    """First and last cells that can hold a point within ``reach`` (m) of coordinate v.

    For a point w (a float) with |w - v| < reach exactly, fl(v - reach) <= w <= fl(v + reach)
    (rounding is monotone and w is representable), so, ``cell_index`` being
    non-decreasing, cell_index(w) lies between the cells of the two rounded ends. This
    holds whatever the rounding of the cell arithmetic, unlike taking one cell either
    side of v's own cell: with cells exactly as wide as the search radius, a pair just
    inside the radius can round two cells apart (docs/bench/neighbour-exactness.md)."""
    return cell_index(v - reach, origin, inv, n_cells), cell_index(v + reach, origin, inv, n_cells)


@njit(cache=True)
def cell_sort(x, y, cell_size):
    """Counting sort of points into square cells.

    Returns (order, cell_start, xmin, ymin, size, ncx, ncy): ``order`` lists point
    indices cell by cell (row-major), and cell c holds order[cell_start[c]:cell_start[c+1]].
    """
    n = x.shape[0]
    xmin, ymin, size, ncx, ncy = _cell_grid(x, y, n, cell_size)
    inv = 1.0 / size
    cell_of = np.empty(n, np.int64)
    counts = np.zeros(ncx * ncy + 1, np.int64)
    for i in range(n):
        c = cell_index(y[i], ymin, inv, ncy) * ncx + cell_index(x[i], xmin, inv, ncx)
        cell_of[i] = c
        counts[c + 1] += 1
    for c in range(ncx * ncy):
        counts[c + 1] += counts[c]
    cell_start = counts.copy()
    fill = counts[:-1].copy()
    order = np.empty(n, np.int64)
    for i in range(n):
        c = cell_of[i]
        order[fill[c]] = i
        fill[c] += 1
    return order, cell_start, xmin, ymin, size, ncx, ncy


@njit(cache=True, parallel=True)
def _count(x, y, l, n_query, kind, order, cell_start, xmin, ymin, size, ncx, ncy):
    counts = np.zeros(n_query, np.int64)
    inv = 1.0 / size
    for k in prange(n_query):
        xk = x[k]
        yk = y[k]
        lk = l[k]
        x_lo, x_hi = cell_range(xk, size, xmin, inv, ncx)
        y_lo, y_hi = cell_range(yk, size, ymin, inv, ncy)
        c = 0
        for jy in range(y_lo, y_hi + 1):
            for jx in range(x_lo, x_hi + 1):
                cell = jy * ncx + jx
                for s in range(cell_start[cell], cell_start[cell + 1]):
                    j = order[s]
                    if j == k:
                        continue
                    dx = xk - x[j]
                    dy = yk - y[j]
                    radius = support_radius(0.5 * (lk + l[j]), kind)
                    if dx * dx + dy * dy < radius * radius:
                        c += 1
        counts[k] = c
    return counts


@njit(cache=True, parallel=True)
def _fill(x, y, l, n_query, kind, order, cell_start, xmin, ymin, size, ncx, ncy, offsets, neighbours):
    inv = 1.0 / size
    for k in prange(n_query):
        _fill_query(k, x, y, l, kind, order, cell_start, xmin, ymin, size, inv, ncx, ncy, offsets, neighbours)


@njit(cache=True, inline="always")
def _fill_query(k, x, y, l, kind, order, cell_start, xmin, ymin, size, inv, ncx, ncy, offsets, neighbours):
    """Query k's neighbours into neighbours[offsets[k]:], in cell and cell-list order."""
    xk = x[k]
    yk = y[k]
    lk = l[k]
    x_lo, x_hi = cell_range(xk, size, xmin, inv, ncx)
    y_lo, y_hi = cell_range(yk, size, ymin, inv, ncy)
    p = offsets[k]
    for jy in range(y_lo, y_hi + 1):
        for jx in range(x_lo, x_hi + 1):
            cell = jy * ncx + jx
            for s in range(cell_start[cell], cell_start[cell + 1]):
                j = order[s]
                if j == k:
                    continue
                dx = xk - x[j]
                dy = yk - y[j]
                radius = support_radius(0.5 * (lk + l[j]), kind)
                if dx * dx + dy * dy < radius * radius:
                    neighbours[p] = j
                    p += 1


LARGE_FACTOR = 2.0   # a smoothing length above this many times the median is "large"


@njit(cache=True)
def split_length(smoothing_length):
    """LARGE_FACTOR times the median of at most ~4096 evenly strided smoothing lengths (m):
    above it a particle goes to the search's large-l cell grid. (A full median of 1e6
    points costs as much as a tenth of the search.)"""
    return LARGE_FACTOR * np.median(smoothing_length[::max(1, smoothing_length.shape[0] // 4096)])


@njit(cache=True, parallel=True)
def _visit_two_grids(x, y, l, n_query, kind, small, order_s, start_s, xs0, ys0, xs1, ys1, size_s, ncx_s,
                     ncy_s, large, order_b, start_b, xb0, yb0, xb1, yb1, size_b, ncx_b, ncy_b, l_split, l_max,
                     offsets, neighbours, fill):
    """Count (fill False) or write (fill True) the lists of the first n_query points
    against two cell grids: ``small`` points (l <= l_split) in cells of s l_split and
    ``large`` ones in cells of s l_max (members' boxes [xs0, xs1] x [ys0, ys1] and
    [xb0, xb1] x [yb0, yb1], m). A query k reaches the cells within s (l_k + l_split) / 2
    on the first grid and s (l_k + l_max) / 2 on the second, the largest pair radius
    s l_kj either can hold, found by ``cell_range`` with the cell arithmetic of the sort."""
    counts = np.zeros(n_query, np.int64)
    for k in prange(n_query):
        xk = x[k]
        yk = y[k]
        lk = l[k]
        c = 0
        p = offsets[k] if fill else 0
        for grid in range(2):
            if grid == 0:
                members, order, start, gx0, gy0, gx1, gy1 = small, order_s, start_s, xs0, ys0, xs1, ys1
                size, ncx, ncy = size_s, ncx_s, ncy_s
                reach_len = support_radius(0.5 * (lk + l_split), kind)
            else:
                members, order, start, gx0, gy0, gx1, gy1 = large, order_b, start_b, xb0, yb0, xb1, yb1
                size, ncx, ncy = size_b, ncx_b, ncy_b
                reach_len = support_radius(0.5 * (lk + l_max), kind)
            if members.shape[0] == 0:
                continue
            # skip a grid whose members' box lies beyond reach_len: fl(xk + reach_len) < gx0 <= x_j
            # rules out |xk - x_j| < reach_len, by the rounding argument of ``cell_range``
            if xk + reach_len < gx0 or xk - reach_len > gx1 or yk + reach_len < gy0 or yk - reach_len > gy1:
                continue
            inv = 1.0 / size
            x_lo, x_hi = cell_range(xk, reach_len, gx0, inv, ncx)
            y_lo, y_hi = cell_range(yk, reach_len, gy0, inv, ncy)
            for jy in range(y_lo, y_hi + 1):
                for jx in range(x_lo, x_hi + 1):
                    cell = jy * ncx + jx
                    for s in range(start[cell], start[cell + 1]):
                        j = members[order[s]]
                        if j == k:
                            continue
                        dx = xk - x[j]
                        dy = yk - y[j]
                        radius = support_radius(0.5 * (lk + l[j]), kind)
                        if dx * dx + dy * dy < radius * radius:
                            if fill:
                                neighbours[p] = j
                                p += 1
                            c += 1
        counts[k] = c
    return counts


@njit(cache=True)
def build_neighbours(x, y, smoothing_length, n_query, kind):
    """Neighbour lists (offsets int64[n_query+1], neighbours int32[...]) of the first
    n_query points among all points (x, y), m; smoothing_length in m.

    One grid of cells s max(l) wide when l varies by less than LARGE_FACTOR over its
    median; otherwise two, so that a few particles with a large l (thin ice at a
    diverging edge, up to 4 l0) do not widen every particle's search: the others sit
    in cells of s (LARGE_FACTOR median l; the median of a strided sample), the large
    ones in cells of s max(l), and
    each query searches both as far as its largest possible pair radius reaches.
    """
    n = x.shape[0]
    if n == 0 or n_query == 0:
        return np.zeros(n_query + 1, np.int64), np.zeros(0, np.int32)
    lmax = 0.0
    for i in range(n):
        if smoothing_length[i] > lmax:
            lmax = smoothing_length[i]
    l_split = split_length(smoothing_length)
    offsets = np.zeros(n_query + 1, np.int64)
    if lmax <= l_split:
        cell = support_radius(lmax, kind)
        order, cell_start, xmin, ymin, size, ncx, ncy = cell_sort(x, y, cell)
        counts = _count(x, y, smoothing_length, n_query, kind, order, cell_start, xmin, ymin, size, ncx, ncy)
        for k in range(n_query):
            offsets[k + 1] = offsets[k] + counts[k]
        neighbours = np.empty(offsets[n_query], np.int32)
        _fill(x, y, smoothing_length, n_query, kind, order, cell_start, xmin, ymin, size, ncx, ncy,
              offsets, neighbours)
        return offsets, neighbours
    small = np.flatnonzero(smoothing_length <= l_split)
    large = np.flatnonzero(smoothing_length > l_split)
    x_s = x[small]
    y_s = y[small]
    x_b = x[large]
    y_b = y[large]
    order_s, start_s, xs0, ys0, size_s, ncx_s, ncy_s = cell_sort(x_s, y_s, support_radius(l_split, kind))
    order_b, start_b, xb0, yb0, size_b, ncx_b, ncy_b = cell_sort(x_b, y_b, support_radius(lmax, kind))
    xs1 = x_s.max()
    ys1 = y_s.max()
    xb1 = x_b.max()
    yb1 = y_b.max()
    none = np.zeros(0, np.int32)
    counts = _visit_two_grids(x, y, smoothing_length, n_query, kind, small, order_s, start_s, xs0, ys0, xs1, ys1,
                              size_s, ncx_s, ncy_s, large, order_b, start_b, xb0, yb0, xb1, yb1, size_b, ncx_b,
                              ncy_b, l_split, lmax, offsets, none, False)
    for k in range(n_query):
        offsets[k + 1] = offsets[k] + counts[k]
    neighbours = np.empty(offsets[n_query], np.int32)
    _visit_two_grids(x, y, smoothing_length, n_query, kind, small, order_s, start_s, xs0, ys0, xs1, ys1, size_s,
                     ncx_s, ncy_s, large, order_b, start_b, xb0, yb0, xb1, yb1, size_b, ncx_b, ncy_b, l_split,
                     lmax, offsets, neighbours, True)
    return offsets, neighbours


@njit(cache=True)
def _band_margin(x, y, n, xmin, ymin, size):
    """A length (m) far above the rounding of the cell arithmetic (cell edges
    origin + j size against int((v - origin) / size), and the query's distances to
    them): 1e-6 of a cell plus 1e-9 of the largest coordinate magnitude. A band
    bound moved out by it can only widen the cells ``_scan_padded`` visits."""
    big = max(abs(xmin), abs(ymin))
    for i in range(n):
        big = max(big, abs(x[i]), abs(y[i]))
    return 1e-6 * size + 1e-9 * big


@njit(cache=True, parallel=True)
def _scan_padded(x, y, l, n_query, kind, xs, ys, ls, order, cell_start, xmin, ymin, size, ncx, ncy, cap, rows,
                 lmax):
    """``_count`` and ``_fill`` in one pass: the lists of the first n_query points, in the
    order ``_fill`` writes them, into fixed rows of ``cap`` slots (``rows[k * cap + c]``);
    returns every query's full count (a row holding more than ``cap`` is only counted
    past its cap). The candidates are read from cell-ordered copies (xs, ys, ls =
    x, y, l at ``order``), so the scan streams memory; the arithmetic is ``_count``'s.
    Of the cells ``_count`` visits it skips those that cannot hold a neighbour: a row of
    cells whose band lies farther in y than the query's largest pair radius
    R = s (l_k + lmax) / 2, and, in a row at y distance d, the cells beyond
    sqrt(R^2 - d^2) in x (found by ``cell_range``), both with a margin of
    ``_band_margin`` for the rounding of the cell arithmetic; every pair the test can
    accept is still visited, in the same order, so the lists are the same."""
    counts = np.zeros(n_query, np.int64)
    inv = 1.0 / size
    margin = _band_margin(x, y, n_query, xmin, ymin, size)
    for k in prange(n_query):
        xk = x[k]
        yk = y[k]
        lk = l[k]
        x_lo, x_hi = cell_range(xk, size, xmin, inv, ncx)
        y_lo, y_hi = cell_range(yk, size, ymin, inv, ncy)
        c = 0
        base = k * cap
        reach = support_radius(0.5 * (lk + lmax), kind) + margin
        for jy in range(y_lo, y_hi + 1):
            # the y distance from the query to the row's band (cell 0 and the last cell
            # also hold the points the clamp of ``cell_index`` puts there)
            gap = 0.0
            if jy > 0:
                gap = max(gap, ymin + jy * size - yk)
            if jy < ncy - 1:
                gap = max(gap, yk - (ymin + (jy + 1) * size))
            gap = max(gap - margin, 0.0)
            if gap >= reach:
                continue
            half = math.sqrt(reach * reach - gap * gap) + margin
            rx_lo, rx_hi = cell_range(xk, half, xmin, inv, ncx)
            rx_lo = max(rx_lo, x_lo)
            rx_hi = min(rx_hi, x_hi)
            # cells rx_lo..rx_hi of a row are consecutive in the sort: one run of candidates
            for s in range(cell_start[jy * ncx + rx_lo], cell_start[jy * ncx + rx_hi + 1]):
                j = order[s]
                if j == k:
                    continue
                dx = xk - xs[s]
                dy = yk - ys[s]
                radius = support_radius(0.5 * (lk + ls[s]), kind)
                # written whether or not a neighbour (no branch on the distance): a slot
                # past the count is overwritten by the next neighbour or never read
                if c < cap:
                    rows[base + c] = j
                c += dx * dx + dy * dy < radius * radius
        counts[k] = c
    return counts


@njit(cache=True, parallel=True)
def _compact_rows(n_query, cap, rows, counts, offsets, neighbours):
    """Copy the rows of ``_scan_padded`` that fit their cap into the CSR array."""
    for k in prange(n_query):
        c = counts[k]
        if c <= cap:
            base = k * cap
            p = offsets[k]
            for i in range(c):
                neighbours[p + i] = rows[base + i]


@njit(cache=True, parallel=True)
def _fill_rows(x, y, l, kind, order, cell_start, xmin, ymin, size, ncx, ncy, offsets, neighbours, which):
    """``_fill`` for the queries ``which`` only (rows that overflowed their cap)."""
    inv = 1.0 / size
    for i in prange(which.shape[0]):
        _fill_query(which[i], x, y, l, kind, order, cell_start, xmin, ymin, size, inv, ncx, ncy, offsets, neighbours)


ROW_CAP = 32   # slots per query of the one-pass search (Bohai 1 km: 27 neighbours on average, 6 % of rows more)


@njit(cache=True)
def build_neighbours_one_pass(x, y, smoothing_length, n_query, kind, rows, out):
    """``build_neighbours`` with the same lists to the bit, in fewer passes, for the
    parallel kernels of large sets: where one cell grid serves (l varies by less than
    LARGE_FACTOR over its median) and ``rows`` has ROW_CAP int32 slots per query, the
    distances are computed once (``_scan_padded``) instead of twice (count, then fill),
    on cell-ordered copies of the coordinates, and a query with more than ROW_CAP
    neighbours is filled again by the scan of ``_fill``. Elsewhere (or with a shorter
    ``rows``), ``build_neighbours``. The lists are written into ``out`` (int32) when it
    is long enough, else into a new array 10 % longer than needed (buffers the caller
    keeps from step to step: fresh arrays of the pair count cost their page faults).
    Returns (offsets, buffer, n_pairs): the lists are buffer[:n_pairs]."""
    n = x.shape[0]
    if n == 0 or n_query == 0:
        return np.zeros(n_query + 1, np.int64), out, 0
    lmax = 0.0
    for i in range(n):
        if smoothing_length[i] > lmax:
            lmax = smoothing_length[i]
    if lmax > split_length(smoothing_length) or rows.shape[0] < n_query * ROW_CAP:
        offsets, neighbours = build_neighbours(x, y, smoothing_length, n_query, kind)
        return offsets, neighbours, neighbours.shape[0]
    cell = support_radius(lmax, kind)
    order, cell_start, xmin, ymin, size, ncx, ncy = cell_sort(x, y, cell)
    xs = np.empty(n)
    ys = np.empty(n)
    ls = np.empty(n)
    for s in range(n):
        j = order[s]
        xs[s] = x[j]
        ys[s] = y[j]
        ls[s] = smoothing_length[j]
    counts = _scan_padded(x, y, smoothing_length, n_query, kind, xs, ys, ls, order, cell_start, xmin, ymin, size,
                          ncx, ncy, ROW_CAP, rows, lmax)
    offsets = np.zeros(n_query + 1, np.int64)
    over = 0
    for k in range(n_query):
        offsets[k + 1] = offsets[k] + counts[k]
        if counts[k] > ROW_CAP:
            over += 1
    n_pairs = offsets[n_query]
    neighbours = out if out.shape[0] >= n_pairs else np.empty(n_pairs + n_pairs // 10, np.int32)
    _compact_rows(n_query, ROW_CAP, rows, counts, offsets, neighbours)
    if over:
        which = np.empty(over, np.int64)
        i = 0
        for k in range(n_query):
            if counts[k] > ROW_CAP:
                which[i] = k
                i += 1
        _fill_rows(x, y, smoothing_length, kind, order, cell_start, xmin, ymin, size, ncx, ncy, offsets,
                   neighbours, which)
    return offsets, neighbours, n_pairs


def spatial_order(x: np.ndarray, y: np.ndarray, cell_size: float) -> np.ndarray:
    """A permutation of the points that visits them cell by cell, so that neighbours
    sit close in memory (used to reorder the working arrays each step)."""
    if x.shape[0] == 0:
        return np.zeros(0, np.int64)
    order, *_ = cell_sort(np.ascontiguousarray(x, np.float64), np.ascontiguousarray(y, np.float64),
                          float(cell_size))
    return order


def skin_displacement(moved_max: float, min_dx: float, max_dx: float, min_dy: float, max_dy: float) -> float:
    """What uses up a Verlet skin, in m: for the displacements d_i of the listed particles
    since their lists were built, the largest |d_i - c| for one common vector c, bounded by
    the smaller of ``moved_max`` = max |d_i| (c = 0, the usual test) and the half-diagonal
    of the displacements' bounding box (c at its centre; min/max of d_x and d_y given).
    A pair's distance changes by at most |d_i - d_j| <= |d_i - c| + |d_j - c| for any c, so
    lists built with a skin s l stay complete while this stays below s l / 2 either way;
    with the box a drift common to all the ice no longer uses the skin up. Valid for
    particle-particle pairs only: the skin is used only without walls or coast (no mirror
    ghosts, whose displacement mirrors their parent's; ``DynamicsModel``)."""
    return min(moved_max, 0.5 * math.hypot(max_dx - min_dx, max_dy - min_dy))
