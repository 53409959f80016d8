"""The ``icedrift`` command line (shared CONTRACT.md, "Command line").

Exit codes: 0 ok; 2 bad input or bad scene, with one line on stderr naming the
file, variable or key; 1 any other failure.
"""
from __future__ import annotations

import gc
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.console import Console
from rich.table import Table

from forecast.errors import UserError

_ONE_SHOT = False  # set by main() for ``icedrift run`` in the console script's own process

app = typer.Typer(add_completion=False, no_args_is_help=True, help="Sea-ice drift forecasts.")
err = Console(stderr=True)
out = Console()


def _fail(exc: BaseException) -> None:
    if isinstance(exc, UserError):
        err.print(f"icedrift: error: {exc}", markup=False, highlight=False, soft_wrap=True)
        raise typer.Exit(2)
    if isinstance(exc, ImportError) and exc.name == "dask" and sys.modules.get("dask", False) is None:
        err.print("icedrift: failed: this forecast needs dask, which `icedrift run` leaves out "
                  "(service.cli._single_forecast_without_dask)", markup=False, highlight=False, soft_wrap=True)
        raise typer.Exit(1)
    err.print(f"icedrift: failed: {type(exc).__name__}: {exc}", markup=False, highlight=False, soft_wrap=True)
    raise typer.Exit(1)


@app.command()
def run(
    scene: Annotated[Path, typer.Argument(help="Scene file (TOML).")],
    out_dir: Annotated[Optional[Path], typer.Option("--out", help="Run folder (default ./runs/<name>-<start>).")] = None,
    sets: Annotated[Optional[list[str]], typer.Option("--set", help="Override a scene key: key.path=value.")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", help="No progress bar.")] = False,
):
    """Run one forecast and write its products."""
    from forecast.runcli import run_cli

    try:
        code = run_cli(scene, out_dir, sets or [], out, show_progress=not quiet, one_shot=_ONE_SHOT)
    except (typer.Exit, KeyboardInterrupt):
        raise
    except BaseException as exc:  # noqa: BLE001 - every failure maps to an exit code
        _fail(exc)
    raise typer.Exit(code)


@app.command()
def ensemble(
    scene: Annotated[Path, typer.Argument(help="Scene file (TOML) with an [ensemble] section.")],
    out_dir: Annotated[Optional[Path], typer.Option("--out", help="Run folder (default ./runs/<name>-<start>-ensemble).")] = None,
    sets: Annotated[Optional[list[str]], typer.Option("--set", help="Override a scene key: key.path=value.")] = None,
    scheduler: Annotated[Optional[str], typer.Option(
        "--scheduler", help="tcp://host:port of a dask scheduler (default $ICEDRIFT_DASK_SCHEDULER, else a LocalCluster).")] = None,
    workers: Annotated[Optional[int], typer.Option("--workers", help="LocalCluster worker processes.")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", help="No progress bar.")] = False,
):
    """Run an ensemble forecast on dask and write its probabilistic products."""
    from forecast.ensemble.cli import run_ensemble_cli

    try:
        code = run_ensemble_cli(scene, out_dir, sets or [], out, show_progress=not quiet,
                                scheduler=scheduler, workers=workers)
    except (typer.Exit, KeyboardInterrupt):
        raise
    except BaseException as exc:  # noqa: BLE001 - every failure maps to an exit code
        _fail(exc)
    raise typer.Exit(code)


@app.command()
def serve(
    host: Annotated[str, typer.Option(help="Address to bind.")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="Port to bind.")] = 8000,
):
    """Start the HTTP service and its scheduler."""
    from service.main import serve as _serve

    _serve(host=host, port=port)


@app.command()
def verify(
    quick: Annotated[bool, typer.Option("--quick", help="Shorter, coarser cases.")] = False,
    case: Annotated[Optional[list[str]], typer.Option("--case", help="Run only these cases.")] = None,
):
    """Run the verification cases and print error against tolerance."""
    from rich.markup import escape

    from forecast.verify import discover, run_all

    unknown = sorted(set(case or ()) - set(discover()))
    if unknown:
        err.print(f"icedrift: error: unknown verification case(s) {unknown}; known: {sorted(discover())}",
                  markup=False, highlight=False, soft_wrap=True)
        raise typer.Exit(2)
    results = run_all(quick=quick, names=case or None)
    table = Table(title="icedrift verify" + (" --quick" if quick else ""))
    for col in ("case", "quantity", "measured", "tolerance", "result"):
        table.add_column(col)
    for r in results:
        table.add_row(escape(r.case), escape(r.quantity), f"{r.measured:.3g}", f"{r.tolerance:.3g}",
                      "[green]pass[/green]" if r.passed else "[red]FAIL[/red]")
    out.print(table)
    failed = [r for r in results if not r.passed]
    for r in failed:   # one unwrapped line each: the table wraps long quantities
        out.print(f"FAIL {r.case}: {r.quantity} (measured {r.measured:.3g}, tolerance {r.tolerance:.3g})",
                  markup=False, highlight=False, soft_wrap=True)
    names = ", ".join(dict.fromkeys(r.case for r in failed))
    out.print(f"{len(results) - len(failed)} passed, {len(failed)} failed" + (f": {names}" if failed else ""),
              markup=False, highlight=False, soft_wrap=True)
    raise typer.Exit(1 if failed or not results else 0)


@app.command()
def bench(
    names: Annotated[Optional[list[str]], typer.Argument(help="Benchmarks to run (default all).")] = None,
    quick: Annotated[bool, typer.Option("--quick", help="Smaller sizes, for a smoke check.")] = False,
    json_out: Annotated[Optional[Path], typer.Option("--json", help="Write results as JSON here.")] = None,
    list_only: Annotated[bool, typer.Option("--list", help="List the benchmarks and exit.")] = False,
):
    """Run the benchmarks: run time against error, stability, scaling."""
    from forecast.bench import discover, run as run_bench

    if list_only:
        for name in sorted(discover()):
            out.print(name)
        raise typer.Exit(0)
    try:
        res = run_bench(names, quick, str(json_out) if json_out else None)
    except KeyError as exc:
        err.print(f"icedrift: error: {exc.args[0]}", markup=False)
        raise typer.Exit(2)
    except UserError as exc:
        _fail(exc)
    for name, vals in res["results"].items():
        table = Table(title=name)
        table.add_column("measure")
        table.add_column("value")
        for k, v in vals.items():
            table.add_row(str(k), f"{v:.4g}" if isinstance(v, float) else str(v))
        out.print(table)
    out.print(res["machine"])
    for name, error in res["failed"].items():
        out.print(f"FAIL {name}: {error}", markup=False, highlight=False, soft_wrap=True)
    raise typer.Exit(1 if res["failed"] else 0)


def _single_forecast_without_dask() -> None:
    """Mark dask absent for this process (its ``sys.modules`` entry None, Python's way to
    make an import fail) when it is about to run ``icedrift run``.

    A single forecast uses no dask, but xarray imports dask (0.3-0.5 s, a tenth of the
    seed case's run) only to ask, for every array it makes, whether it is a dask array;
    with dask absent it answers no at once. Only the console script's own process does
    this, and only for ``run``: ensembles, the service and anything that calls ``app``
    in a process of its own (the tests) keep dask."""
    if "dask" not in sys.modules:
        sys.modules["dask"] = None


def _exit_without_final_collection() -> None:
    """Move every live object to the collector's permanent generation before the process
    exits after ``icedrift run``.

    At shutdown CPython runs a full cyclic collection over everything the run loaded
    (numba's compiled kernels and types, xarray, matplotlib): 0.48 s of the seed case's
    5.4 s, measured with py-spy (``gc_collect_main`` in the last samples) and by timing
    the exit with and without this (0.06 s). Frozen objects are not collected; the
    operating system frees the memory. Everything the run writes is closed by the
    pipeline before it returns (forecast.pipeline), so no finaliser is needed for it."""
    gc.freeze()


def main() -> None:
    global _ONE_SHOT
    single = sys.argv[1:2] == ["run"]
    if single:
        _single_forecast_without_dask()
        _ONE_SHOT = True
    try:
        app()
    except SystemExit:
        if single:
            _exit_without_final_collection()
        raise
    except BaseException as exc:  # noqa: BLE001
        if isinstance(exc, UserError):
            print(f"icedrift: error: {exc}", file=sys.stderr)
            sys.exit(2)
        raise


if __name__ == "__main__":
    main()
