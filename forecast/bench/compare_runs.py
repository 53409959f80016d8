"""Compare the NetCDF products of two run folders variable by variable (bit identity).

    python -m forecast.bench.compare_runs RUN_A RUN_B [PRODUCT ...]

PRODUCT defaults to particles.nc and fields.nc. Every variable of each product is
compared with ``numpy.array_equal`` (NaN equal to NaN, masked values read as NaN for
floating-point variables), and its shape and dtype too; attributes are not compared
(they hold run times and paths). Used for the "results stay bit-identical" checks of
optimisations (docs/bench/pipeline.md). Exit status 0 when everything is identical,
1 when something differs, 2 when a product or variable is missing from one side.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path

import netCDF4
import numpy as np

DEFAULT_PRODUCTS = ("particles.nc", "fields.nc")


@dataclass
class Comparison:
    """What differs between two runs: per product, the variables that differ (with the
    largest absolute difference where both are numeric) and those on one side only."""

    differing: dict[str, dict[str, float | None]] = field(default_factory=dict)
    missing: list[str] = field(default_factory=list)
    compared: int = 0

    @property
    def identical(self) -> bool:
        return not self.differing and not self.missing


def _values(var) -> np.ndarray:
    data = var[...]
    if np.ma.isMaskedArray(data):
        data = data.filled(np.nan) if data.dtype.kind == "f" else data.filled()
    return np.asarray(data)


def _largest_difference(a: np.ndarray, b: np.ndarray) -> float | None:
    if a.shape != b.shape or a.dtype.kind not in "fiu" or b.dtype.kind not in "fiu":
        return None
    both = np.isfinite(a) & np.isfinite(b) if a.dtype.kind == "f" else np.ones(a.shape, bool)
    if not both.any():
        return None
    return float(np.max(np.abs(a[both].astype(np.float64) - b[both].astype(np.float64))))


def compare_runs(run_a: Path, run_b: Path, products=DEFAULT_PRODUCTS) -> Comparison:
    """Compare ``products`` of two run folders (see the module docstring)."""
    result = Comparison()
    for product in products:
        path_a, path_b = Path(run_a) / product, Path(run_b) / product
        if not (path_a.is_file() and path_b.is_file()):
            result.missing.append(product if path_a.is_file() or path_b.is_file() else f"{product} (both)")
            continue
        with netCDF4.Dataset(path_a) as nc_a, netCDF4.Dataset(path_b) as nc_b:
            names_a, names_b = set(nc_a.variables), set(nc_b.variables)
            result.missing.extend(f"{product}:{name}" for name in sorted(names_a ^ names_b))
            for name in sorted(names_a & names_b):
                a, b = _values(nc_a.variables[name]), _values(nc_b.variables[name])
                result.compared += 1
                same = a.shape == b.shape and a.dtype == b.dtype and (
                    np.array_equal(a, b, equal_nan=True) if a.dtype.kind == "f" else np.array_equal(a, b))
                if not same:
                    result.differing.setdefault(product, {})[name] = _largest_difference(a, b)
    return result


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) < 2:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    result = compare_runs(Path(args[0]), Path(args[1]), tuple(args[2:]) or DEFAULT_PRODUCTS)
    for item in result.missing:
        print(f"missing on one side: {item}")
    for product, names in result.differing.items():
        for name, largest in names.items():
            print(f"differs: {product}:{name}" + ("" if largest is None else f" (largest difference {largest:.3g})"))
    print(f"{result.compared} variables compared: " + ("identical" if result.identical else "NOT identical"))
    if result.missing:
        return 2
    return 0 if result.identical else 1


if __name__ == "__main__":
    sys.exit(main())
