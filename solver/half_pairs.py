"""Symmetric half pair lists for the large-set mEVP kernel (docs/bench/mevp-half-lists.md).

Pair gradients use the symmetric pair smoothing length l_kj = (l_k + l_j) / 2
(``solver.sph.pair_kernel_gradients``): x_j - x_k is the exact negation of x_k - x_j and
the kernel factor is the same number, so grad_k W_kj = -grad_j W_jk to the bit. A pair
of two real particles can then be visited once per pass, its term added to both:
    strain rate  G_k += m_j d g,  G_j += m_k d g,   d = V_j - V_k, g = grad_k W_kj
    divergence   t = (q_j + q_k) . g,  a_k += m_j t,  a_j -= m_k t
The second is the exact negation of what j's own list would give, so internal forces
still cancel pairwise.

The real particles (cell-ordered) are split into ``chunks`` contiguous ranges, one per
``prange`` iteration. A pair within one range is listed once, under its smaller index,
and updates both ends ("two-sided"): only that range's loop writes either end, in a
fixed order, so there is no race. Every other entry is "one-sided" and updates its own
particle only: mirror ghosts (indices >= n_real, whose forces act on the real particle
alone), and pairs whose ends lie in different ranges, which stay in both lists as in the
full lists. The result does not depend on which thread runs which range, nor on how
many threads there are, for a given chunk count.

The active set's frozen particles (``inactive``) keep their velocity and stress for the
whole solve: their pair sums are not needed, only what they contribute to active
neighbours. A frozen particle's list keeps its two-sided entries towards active
particles (their sums for the frozen one are computed and not used) and nothing else; an
active particle's two-sided entry towards a frozen one becomes one-sided.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange


def chunk_bounds(n_real: int, chunks: int) -> np.ndarray:
    """Start of each of ``chunks`` near-equal contiguous ranges of [0, n_real), and n_real (int64)."""
    return (np.arange(chunks + 1, dtype=np.int64) * n_real) // chunks


@njit(cache=True, inline="always")
def _kind(k, j, lo, hi, n_real, frozen):
    """0: drop, 1: two-sided (k < j, same range), 2: one-sided."""
    if j == k:
        return 0
    if j >= n_real or j < lo or j >= hi:
        return 0 if frozen[k] else 2
    if j < k:
        return 0
    if frozen[k]:
        return 0 if frozen[j] else 1
    return 2 if frozen[j] else 1


@njit(cache=True, parallel=True)
def build_half_pairs(n_real, offsets, neighbours, dw_x, dw_y, bounds, frozen):
    """Half lists from the full CSR lists of the real particles.

    Returns (start, split, nb, gx, gy, balanced): particle k's entries are
    [start[k], start[k+1]), the two-sided ones first, up to split[k]; nb (int32) the
    neighbour, gx, gy the unweighted pair gradient grad_k W_kj (1/m3) in list order.
    ``balanced`` is False when, within a range, the real pairs listed with j > k are not
    as many as those with j < k (lists that are not symmetric: use the full lists)."""
    chunks = bounds.shape[0] - 1
    two = np.zeros(n_real, np.int64)
    one = np.zeros(n_real, np.int64)
    up = np.zeros(chunks, np.int64)
    down = np.zeros(chunks, np.int64)
    for c in prange(chunks):
        lo = bounds[c]
        hi = bounds[c + 1]
        n_up = 0
        n_down = 0
        for k in range(lo, hi):
            n_two = 0
            n_one = 0
            for p in range(offsets[k], offsets[k + 1]):
                j = neighbours[p]
                if j != k and j >= lo and j < hi:
                    if j > k:
                        n_up += 1
                    else:
                        n_down += 1
                kind = _kind(k, j, lo, hi, n_real, frozen)
                if kind == 1:
                    n_two += 1
                elif kind == 2:
                    n_one += 1
            two[k] = n_two
            one[k] = n_one
        up[c] = n_up
        down[c] = n_down
    start = np.empty(n_real + 1, np.int64)
    split = np.empty(n_real, np.int64)
    start[0] = 0
    for k in range(n_real):
        split[k] = start[k] + two[k]
        start[k + 1] = split[k] + one[k]
    total = start[n_real]
    nb = np.empty(total, np.int32)
    gx = np.empty(total)
    gy = np.empty(total)
    for c in prange(chunks):
        lo = bounds[c]
        hi = bounds[c + 1]
        for k in range(lo, hi):
            a = start[k]
            b = split[k]
            for p in range(offsets[k], offsets[k + 1]):
                j = neighbours[p]
                kind = _kind(k, j, lo, hi, n_real, frozen)
                if kind == 1:
                    nb[a] = j
                    gx[a] = dw_x[p]
                    gy[a] = dw_y[p]
                    a += 1
                elif kind == 2:
                    nb[b] = j
                    gx[b] = dw_x[p]
                    gy[b] = dw_y[p]
                    b += 1
    balanced = True
    for c in range(chunks):
        if up[c] != down[c]:
            balanced = False
    return start, split, nb, gx, gy, balanced
