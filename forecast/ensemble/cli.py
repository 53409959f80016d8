"""``icedrift ensemble``: load an ensemble scene, run it on dask, print a summary.

Errors propagate to the caller (service.cli), which maps UserError to exit code 2 (one
line naming the file, variable or key) and anything else to 1, as for ``icedrift run``.
"""
from __future__ import annotations

import json
import logging
from pathlib import Path

from rich.console import Console
from rich.table import Table

from forecast.ensemble.runner import EnsembleResult, run_ensemble
from forecast.ensemble.settings import load_ensemble_scene
from forecast.runcli import progress_bar


def default_out_dir(scene) -> Path:
    """./runs/<scene name>-<start as YYYYmmddTHHMMZ>-ensemble."""
    return Path("runs") / f"{scene.name}-{scene.start.strftime('%Y%m%dT%H%MZ')}-ensemble"


def summary_table(result: EnsembleResult, report: dict) -> Table:
    record = result.record
    table = Table(title=f"ensemble written to {result.out_dir}")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    cluster = record["cluster"]
    rows = [("members", f"{len(record['members'])} (seed {record['ensemble']['seed']})"),
            ("cluster", f"{'embedded LocalCluster' if cluster['embedded'] else cluster['scheduler']}, "
                        f"{cluster['workers_at_end']} workers")]
    for platform in report["platforms"]:
        thickness = platform["max_thickness_m"]
        median = thickness.get("q0.5")
        rows.append((f"platform {platform['name']}",
                     f"P(ice arrives) {platform['probability_of_arrival']:.2f}"
                     + (f", median max thickness {median:.2f} m" if median is not None else "")))
    if report.get("verification"):
        rows.append(("SPS against the reference", f"{report['verification']['sps_km2']:.1f} km2"))
    rows.append(("products", ", ".join(sorted(result.products))))
    rows.append(("run time", f"{result.timings.get('total_s', 0.0):.1f} s"))
    for name, value in rows:
        table.add_row(name, value)
    return table


def run_ensemble_cli(scene_path: Path, out_dir: Path | None, sets: list[str], console: Console,
                     show_progress: bool, scheduler: str | None = None, workers: int | None = None) -> int:
    """Run one ensemble forecast; returns the exit code (0). Bad input raises UserError.

    scheduler: ``tcp://host:port`` of an existing dask scheduler (default
    $ICEDRIFT_DASK_SCHEDULER, else an embedded LocalCluster); workers: LocalCluster size.
    """
    scene, settings = load_ensemble_scene(Path(scene_path), list(sets))
    logging.getLogger("distributed").setLevel(logging.WARNING)   # the scheduler's INFO lines are not for users
    target = Path(out_dir) if out_dir is not None else default_out_dir(scene)
    with progress_bar(console, scene.name, show_progress) as progress:
        result = run_ensemble(scene, settings, target, scheduler=scheduler, workers=workers, progress=progress)
    report = json.loads(result.products["ensemble_report.json"].read_text(encoding="utf-8"))
    console.print(summary_table(result, report))
    return 0
