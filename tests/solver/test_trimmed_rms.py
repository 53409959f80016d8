"""The trimmed RMS of the mEVP error rule (``_trimmed_rms``): its radix order gives the
bits of the np.sort definition, with and without the pseudo-iteration kernel's fast-math
flags (it is compiled with them when the kernel calls it)."""
import math

import numba
import numpy as np
import pytest

from solver.rheology import viscous_plastic as vp
from solver.sph import PAIR_SUM_FASTMATH


def _sorted_definition(scaled, frozen, n_active, keep):
    values = np.empty(n_active)
    j = 0
    for k in range(scaled.shape[0]):
        if not frozen[k]:
            values[j] = scaled[k]
            j += 1
    values.sort()
    total = 0.0
    for i in range(keep):
        total += values[i] * values[i]
    return math.sqrt(total / max(keep, 1))


def _cases(nan):
    rng = np.random.default_rng(11)
    for trial in range(600):
        n = int(rng.integers(0, 200)) if trial % 4 else int(rng.integers(0, 4000))
        kind = trial % 6
        if kind == 0:
            x = rng.random(n)
        elif kind == 1:
            x = rng.lognormal(-10, 5, n)
        elif kind == 2:
            x = rng.choice([0.0, -0.0, 1e-300, 5e-324, 1.0, 2.0, np.inf, 3.0], n)
        elif kind == 3:
            x = np.abs(rng.normal(size=n))
        elif kind == 4:
            x = rng.random(n)
            if nan:
                x[rng.random(n) < 0.05] = np.nan
        else:
            x = np.round(rng.random(n) * 10) / 7    # ties
        frozen = rng.random(n) < 0.1
        n_active = int((~frozen).sum())
        for keep in sorted({n_active, n_active - int(0.01 * n_active), n_active // 2, 0}):
            yield x, frozen, n_active, keep


@pytest.mark.parametrize("fastmath", [False, PAIR_SUM_FASTMATH], ids=["plain", "kernel-flags"])
def test_trimmed_rms_bits_of_sorted_definition(fastmath):
    ours = numba.njit(vp._trimmed_rms.py_func, fastmath=fastmath)
    reference = numba.njit(_sorted_definition, fastmath=fastmath)
    for x, frozen, n_active, keep in _cases(nan=fastmath is False):
        a = reference(x, frozen, n_active, keep)
        b = ours(x, frozen, n_active, keep)
        if math.isnan(a):
            assert math.isnan(b)
        else:
            assert np.float64(a).view(np.uint64) == np.float64(b).view(np.uint64), (n_active, keep, a, b)


def test_trimmed_rms_skips_frozen_and_trims_largest():
    scaled = np.array([3.0, 1.0, 100.0, 2.0, -0.0])
    frozen = np.array([False, False, True, False, False])
    assert vp._trimmed_rms(scaled, frozen, 4, 3) == math.sqrt((0.0 + 1.0 + 4.0) / 3)
