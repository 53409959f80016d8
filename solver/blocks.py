"""Fixed blocks for floating-point sums inside parallel loops.

A ``prange`` reduction ``s += x[k]`` adds in an order that the threading layer decides:
workqueue gives each thread one fixed share, but tbb splits the range by work stealing,
so the rounding of a sum, and every stop test and diagnostic that reads it, changed from
run to run. The solver's parallel sums therefore loop over blocks of ``BLOCK`` particles
in ``prange``, add each block in index order into its own slot, and add the slots in
block order afterwards: the same bits under any layer and any thread count. Maxima,
minima and integer counts need no blocks (their result does not depend on the order).
"""
from numba import njit

BLOCK = 2048  # 25 blocks for the 50,000-particle throughput case, ample to share among 2 threads


@njit(cache=True, inline="always")
def block_count(n):
    return (n + BLOCK - 1) // BLOCK


@njit(cache=True, inline="always")
def block_range(b, n):
    lo = b * BLOCK
    return lo, min(lo + BLOCK, n)
