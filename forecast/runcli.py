"""``icedrift run``: load the scene, run the pipeline with a progress bar, print a summary.

Errors propagate to service.cli, which maps UserError to exit code 2 (one line naming
the file, variable or key) and anything else to 1.
"""
from __future__ import annotations

import contextlib
import gc
from collections.abc import Callable, Iterator
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from forecast.pipeline import RunResult, run_forecast
from forecast.scene import load_scene


def default_out_dir(scene) -> Path:
    """./runs/<scene name>-<start as YYYYmmddTHHMMZ>."""
    return Path("runs") / f"{scene.name}-{scene.start.strftime('%Y%m%dT%H%MZ')}"


def summary_table(result: RunResult) -> Table:
    drift = result.summary["drift"]
    table = Table(title=f"forecast written to {result.out_dir}")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    rows = [
        ("particles", f"{result.summary['particles']}"),
        ("net drift of the centroid", f"{drift['net_drift_km']:.1f} km towards {drift.get('drift_bearing_deg') or 0:.0f} deg"),
        ("mean thickness at the end", _number(result.summary.get("final_mean_thickness_m"), "m")),
        ("ice area end / start", _number(result.summary.get("final_relative_area"), "")),
        ("velocity reversals along the bay axis", f"{drift['along_axis_reversals']}"),
    ]
    for name, level in result.summary["platforms"].items():
        rows.append((f"platform {name}", f"risk {level}"))
    rows.append(("products", ", ".join(sorted(result.products))))
    rows.append(("run time", f"{result.timings.get('total_s', 0.0):.1f} s"))
    for name, value in rows:
        table.add_row(name, value)
    return table


@contextlib.contextmanager
def progress_bar(console: Console, name: str, show: bool) -> Iterator[Callable[[float, str], None] | None]:
    """A transient rich progress bar for one run, as the pipeline's progress callback
    (fraction done, stage message); ``None`` when ``show`` is false (``--quiet``)."""
    if not show:
        yield None
        return
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                  TimeElapsedColumn(), console=console, transient=True) as bar:
        task = bar.add_task(name, total=1.0)

        def progress(fraction: float, message: str) -> None:
            bar.update(task, completed=fraction, description=f"{name}: {message}")

        yield progress


def _number(value, unit: str) -> str:
    return "-" if value is None else f"{value:.3g} {unit}".strip()


def _freeze_loaded(stage: str) -> None:
    """Move every object alive at the start of a stage into the garbage collector's
    permanent generation.

    The modules, compiled kernels and inputs loaded so far (numba, xarray, pandas,
    matplotlib) live until the process exits, yet each full collection walks all of
    them again: in the seed case four full collections took 0.19-0.24 s (gc.callbacks),
    during the imports, ingest, the solver's set-up and the figures. Frozen objects are
    not collected; anything of them that becomes garbage stays until the process
    exits, so this is only for a process that runs one forecast (``icedrift run``)."""
    gc.freeze()


def run_cli(scene_path: Path, out_dir: Path | None, sets: list[str], console: Console, show_progress: bool,
            one_shot: bool = False) -> int:
    """Run one forecast; returns the exit code (0). Bad input raises UserError.

    one_shot: the process ends after this run (the console script), so what each stage
    has loaded is frozen out of the garbage collector's work (:func:`_freeze_loaded`)."""
    on_stage = None
    if one_shot:
        _freeze_loaded("start")         # the command line, numba and the pipeline's modules
        on_stage = _freeze_loaded
    scene = load_scene(Path(scene_path), list(sets))
    target = Path(out_dir) if out_dir is not None else default_out_dir(scene)
    with progress_bar(console, scene.name, show_progress) as progress:
        result = run_forecast(scene, target, progress=progress, on_stage=on_stage)
    console.print(summary_table(result))
    for warning in result.warnings:
        console.print(f"warning: {warning}", markup=False, highlight=False)
    return 0
