"""Cell-list neighbour search for SPH with a variable smoothing length.

Particles j are neighbours of particle k when |x_k - x_j| < s l_kj, with the pair
smoothing length l_kj = (l_k + l_j) / 2 (shared PHYSICS.md section 1) and the kernel
support s (3 for the Gaussian, 2 for Wendland C2). The criterion is symmetric in
(k, j), so the lists are symmetric, which the momentum-conserving stress divergence
needs. Cells are at least s * max(l) wide, so a 3 x 3 block of cells holds every
candidate; the search is O(N) and runs in parallel over query particles.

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
        cx = min(int((x[i] - xmin) * inv), ncx - 1)
        cy = min(int((y[i] - ymin) * inv), ncy - 1)
        c = cy * ncx + cx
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
        cx = min(int((xk - xmin) * inv), ncx - 1)
        cy = min(int((yk - ymin) * inv), ncy - 1)
        c = 0
        for jy in range(max(cy - 1, 0), min(cy + 2, ncy)):
            for jx in range(max(cx - 1, 0), min(cx + 2, ncx)):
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
        xk = x[k]
        yk = y[k]
        lk = l[k]
        cx = min(int((xk - xmin) * inv), ncx - 1)
        cy = min(int((yk - ymin) * inv), ncy - 1)
        p = offsets[k]
        for jy in range(max(cy - 1, 0), min(cy + 2, ncy)):
            for jx in range(max(cx - 1, 0), min(cx + 2, ncx)):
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
def _visit_two_grids(x, y, l, n_query, kind, small, order_s, start_s, xs0, ys0, size_s, ncx_s, ncy_s,
                     large, order_b, start_b, xb0, yb0, size_b, ncx_b, ncy_b, l_split, l_max,
                     offsets, neighbours, fill):
    """Count (fill False) or write (fill True) the lists of the first n_query points
    against two cell grids: ``small`` points (l <= l_split) in cells of s l_split and
    ``large`` ones in cells of s l_max. A query k reaches the cells within
    s (l_k + l_split) / 2 on the first grid and s (l_k + l_max) / 2 on the second, the
    largest pair radius s l_kj either can hold."""
    counts = np.zeros(n_query, np.int64)
    for k in prange(n_query):
        xk = x[k]
        yk = y[k]
        lk = l[k]
        c = 0
        p = offsets[k] if fill else 0
        for grid in range(2):
            if grid == 0:
                members, order, start, gx0, gy0 = small, order_s, start_s, xs0, ys0
                size, ncx, ncy = size_s, ncx_s, ncy_s
                reach_len = support_radius(0.5 * (lk + l_split), kind)
            else:
                members, order, start, gx0, gy0 = large, order_b, start_b, xb0, yb0
                size, ncx, ncy = size_b, ncx_b, ncy_b
                reach_len = support_radius(0.5 * (lk + l_max), kind)
            if members.shape[0] == 0:
                continue
            reach = int(math.ceil(reach_len / size))
            cx = int(math.floor((xk - gx0) / size))
            cy = int(math.floor((yk - gy0) / size))
            for jy in range(max(cy - reach, 0), min(cy + reach + 1, ncy)):
                for jx in range(max(cx - reach, 0), min(cx + reach + 1, ncx)):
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
    order_s, start_s, xs0, ys0, size_s, ncx_s, ncy_s = cell_sort(x[small], y[small], support_radius(l_split, kind))
    order_b, start_b, xb0, yb0, size_b, ncx_b, ncy_b = cell_sort(x[large], y[large], support_radius(lmax, kind))
    none = np.zeros(0, np.int32)
    counts = _visit_two_grids(x, y, smoothing_length, n_query, kind, small, order_s, start_s, xs0, ys0, size_s,
                              ncx_s, ncy_s, large, order_b, start_b, xb0, yb0, size_b, ncx_b, ncy_b, l_split,
                              lmax, offsets, none, False)
    for k in range(n_query):
        offsets[k + 1] = offsets[k] + counts[k]
    neighbours = np.empty(offsets[n_query], np.int32)
    _visit_two_grids(x, y, smoothing_length, n_query, kind, small, order_s, start_s, xs0, ys0, size_s, ncx_s,
                     ncy_s, large, order_b, start_b, xb0, yb0, size_b, ncx_b, ncy_b, l_split, lmax, offsets,
                     neighbours, True)
    return offsets, neighbours


def spatial_order(x: np.ndarray, y: np.ndarray, cell_size: float) -> np.ndarray:
    """A permutation of the points that visits them cell by cell, so that neighbours
    sit close in memory (used to reorder the working arrays each step)."""
    if x.shape[0] == 0:
        return np.zeros(0, np.int64)
    order, *_ = cell_sort(np.ascontiguousarray(x, np.float64), np.ascontiguousarray(y, np.float64),
                          float(cell_size))
    return order
