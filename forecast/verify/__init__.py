"""Verification cases (shared PHYSICS.md section 5), runnable as ``icedrift verify``.

Each module in this package registers one or more cases with :func:`case`. A case
is a function ``fn(quick: bool) -> list[CaseResult]``; the same functions back the
pytest tests, so the CLI table and the test suite measure the same thing.
"""
from __future__ import annotations

import importlib
import pkgutil
from dataclasses import dataclass
from typing import Callable


@dataclass
class CaseResult:
    case: str           # e.g. "free-drift"
    quantity: str       # what was measured, e.g. "relative speed error, wind 10 m/s from N"
    measured: float
    tolerance: float
    passed: bool
    detail: str = ""

    @classmethod
    def check(cls, case, quantity, measured, tolerance, detail=""):
        """A result that passes when |measured| <= tolerance (NaN fails)."""
        m = float(measured)
        return cls(case, quantity, m, float(tolerance), bool(abs(m) <= tolerance), detail)


CaseFn = Callable[[bool], list[CaseResult]]
CASES: dict[str, CaseFn] = {}


def case(name: str):
    """Register a verification case under ``name``."""

    def deco(fn: CaseFn) -> CaseFn:
        CASES[name] = fn
        return fn

    return deco


def discover() -> dict[str, CaseFn]:
    """Import every module of this package so that its cases register."""
    for mod in pkgutil.iter_modules(__path__):
        importlib.import_module(f"{__name__}.{mod.name}")
    return CASES


def run_all(quick: bool = False, names: list[str] | None = None) -> list[CaseResult]:
    """The results of every case (or of ``names``). A case that raises is one failed
    result naming the exception, and the cases after it still run."""
    cases = discover()
    out: list[CaseResult] = []
    for name in sorted(cases):
        if names and name not in names:
            continue
        try:
            out.extend(cases[name](quick))
        except Exception as exc:  # noqa: BLE001 - an unstable or broken case is a failed verification
            out.append(CaseResult(name, f"raised {type(exc).__name__}: {exc}", float("nan"), float("nan"), False))
    return out
