"""Shared fixtures of the solver tests."""
from __future__ import annotations

import pytest

from solver.rheology import viscous_plastic as vp


@pytest.fixture
def half_kernel_counter(monkeypatch):
    """A function that, when called, starts counting the calls of the half-list mEVP kernel
    (``pseudo_iterations_half``) for the rest of the test and returns the list they append
    to; called after a test's set-up, the set-up's own solves are not counted."""
    def start() -> list:
        calls: list = []
        kernel = vp.pseudo_iterations_half

        def counted(*args, **kwargs):
            calls.append(1)
            return kernel(*args, **kwargs)

        monkeypatch.setattr(vp, "pseudo_iterations_half", counted)
        return calls

    return start
