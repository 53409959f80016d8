"""Benchmarks, runnable as ``icedrift bench [NAME ...]``.

Each module registers benchmarks with :func:`benchmark`. A benchmark is a function
``fn(quick: bool) -> dict`` returning its measurements (numbers and short text);
the CLI prints them and writes them as JSON, with the machine description, so that
BENCHMARKS.md can quote the command, the machine and the numbers.
"""
from __future__ import annotations

import importlib
import json
import os
import platform
import pkgutil
import time
from pathlib import Path
from typing import Callable

BenchFn = Callable[[bool], dict]
BENCHMARKS: dict[str, BenchFn] = {}


def benchmark(name: str):
    def deco(fn: BenchFn) -> BenchFn:
        BENCHMARKS[name] = fn
        return fn

    return deco


def discover() -> dict[str, BenchFn]:
    for mod in pkgutil.iter_modules(__path__):
        importlib.import_module(f"{__name__}.{mod.name}")
    return BENCHMARKS


def machine() -> dict:
    """A description of the machine for BENCHMARKS.md."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    import numba
    import numpy

    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "numba": numba.__version__,
        "date": time.strftime("%Y-%m-%d"),
    }


def check_json_target(out_json: str) -> None:
    """UserError naming ``--json`` when the file cannot be written: checked before any
    benchmark runs, since they can take hours and their results would be lost at the end."""
    from forecast.errors import UserError

    target = Path(out_json)
    folder = target.parent
    if target.is_dir():
        raise UserError(f"--json {out_json}: is a folder, not a file")
    if not folder.is_dir():
        raise UserError(f"--json {out_json}: the folder {folder} does not exist")
    if not os.access(folder, os.W_OK) or (target.exists() and not os.access(target, os.W_OK)):
        raise UserError(f"--json {out_json}: cannot be written (permission denied)")


def run(names: list[str] | None, quick: bool, out_json: str | None = None) -> dict:
    """Run the benchmarks (all, or ``names``): ``{"machine", "results": {name: measurements},
    "failed": {name: "Error: message"}}``; a benchmark that raises is listed in "failed" and
    the others still run."""
    benches = discover()
    unknown = [n for n in (names or []) if n not in benches]
    if unknown:
        raise KeyError(f"unknown benchmark(s) {unknown}; known: {sorted(benches)}")
    if out_json:
        check_json_target(out_json)
    results = {"machine": machine(), "results": {}, "failed": {}}
    for name in sorted(benches):
        if names and name not in names:
            continue
        t0 = time.perf_counter()
        try:
            res = benches[name](quick)
        except Exception as exc:  # noqa: BLE001 - one broken benchmark keeps the others' numbers
            results["failed"][name] = f"{type(exc).__name__}: {exc}"
            continue
        res.setdefault("wall_s", round(time.perf_counter() - t0, 3))
        results["results"][name] = res
    if out_json:
        partial = Path(out_json).with_name(Path(out_json).name + ".part")
        with open(partial, "w") as fh:
            json.dump(results, fh, indent=2, default=str)
        os.replace(partial, out_json)
    return results
