"""The ``icedrift`` command line as a user runs it: a real process, exit codes, messages."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from forecast.bench import discover as bench_names
from forecast.verify import discover as case_names


def icedrift(*args, timeout=600):
    """Run ``icedrift ARGS`` through the installed entry point's module."""
    return subprocess.run([sys.executable, "-c", "from service.cli import main; main()", *args],
                          capture_output=True, text=True, timeout=timeout)


def test_help_lists_the_contract_commands():
    res = icedrift("--help")
    assert res.returncode == 0
    for command in ("run", "ensemble", "serve", "verify", "bench"):
        assert command in res.stdout


def test_bench_list_names_every_registered_benchmark():
    res = icedrift("bench", "--list")
    assert res.returncode == 0
    assert res.stdout.split() == sorted(bench_names())


def test_unknown_benchmark_is_exit_2_naming_it():
    res = icedrift("bench", "no-such-bench")
    assert res.returncode == 2
    assert "no-such-bench" in res.stderr


def _bench_with_a_marker(marker, *args):
    """``icedrift bench ARGS`` with a benchmark "zz-marker" registered that creates ``marker``."""
    script = ("import sys\n"
              "from pathlib import Path\n"
              "from forecast.bench import benchmark, discover\n"
              "from service.cli import main\n"
              "discover()\n"
              "@benchmark('zz-marker')\n"
              "def _marker(quick):\n"
              f"    Path({str(marker)!r}).write_text('ran')\n"
              "    return {'value': 1.0}\n"
              f"sys.argv = ['icedrift', 'bench', 'zz-marker', *{list(args)!r}]\n"
              "main()\n")
    return subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)


def test_bench_json_that_cannot_be_written_is_exit_2_before_any_benchmark_runs(tmp_path):
    """--json into a missing folder or onto a folder is refused naming it before the
    benchmarks run (they can take hours); it was a traceback after they had run, their
    results lost. A good target gets the JSON, written whole (no .part left)."""
    marker = tmp_path / "ran"
    for target, problem in ((tmp_path / "nowhere" / "out.json", "does not exist"), (tmp_path, "is a folder")):
        res = _bench_with_a_marker(marker, "--json", str(target))
        assert res.returncode == 2, res.stdout + res.stderr
        assert res.stderr.startswith(f"icedrift: error: --json {target}: ") and problem in res.stderr, res.stderr
        assert "Traceback" not in res.stderr and not marker.exists()
    res = _bench_with_a_marker(marker, "--json", str(tmp_path / "out.json"))
    assert res.returncode == 0, res.stdout + res.stderr
    assert json.loads((tmp_path / "out.json").read_text())["results"]["zz-marker"]["value"] == 1.0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json", "ran"]


def test_a_benchmark_that_raises_is_exit_1_naming_it_and_the_others_keep_their_numbers(tmp_path):
    """A benchmark that raises is named with its error, the others still run and are
    written, and the command exits 1; it was a traceback that lost every result."""
    script = ("import sys\n"
              "from forecast.bench import benchmark, discover\n"
              "from service.cli import main\n"
              "discover()\n"
              "@benchmark('zz-raises')\n"
              "def _raises(quick):\n"
              "    raise MemoryError('1e6 particles [quick]')\n"
              "@benchmark('zz-works')\n"
              "def _works(quick):\n"
              "    return {'value': 2.0}\n"
              f"sys.argv = ['icedrift', 'bench', 'zz-raises', 'zz-works', '--json', {str(tmp_path / 'b.json')!r}]\n"
              "main()\n")
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert res.returncode == 1, res.stdout + res.stderr
    assert "Traceback" not in res.stdout + res.stderr
    assert res.stdout.splitlines()[-1] == "FAIL zz-raises: MemoryError: 1e6 particles [quick]"
    written = json.loads((tmp_path / "b.json").read_text())
    assert written["results"]["zz-works"]["value"] == 2.0
    assert written["failed"] == {"zz-raises": "MemoryError: 1e6 particles [quick]"}


def test_unknown_verification_case_is_exit_2_naming_it():
    res = icedrift("verify", "--case", "no-such-case")
    assert res.returncode == 2
    assert "no-such-case" in res.stderr
    assert "dynamics-free-drift" in res.stderr  # the message lists what exists


def test_verify_quick_case_prints_its_table_and_passes():
    assert "dynamics-free-drift" in case_names()
    res = icedrift("verify", "--quick", "--case", "dynamics-free-drift")
    assert res.returncode == 0, res.stdout + res.stderr
    assert "dynamics-free-drift" in res.stdout
    assert " 0 failed" in res.stdout


def test_a_verification_case_that_raises_fails_naming_it_and_the_rest_still_run():
    """A case that raises (an unstable kernel, a bug) is a failed result naming the case and
    the exception, exit 1, no traceback; it was a traceback that named no case and dropped
    the results of every other case."""
    script = ("import sys\n"
              "from forecast.verify import CaseResult, case, discover\n"
              "from service.cli import main\n"
              "discover()\n"
              "@case('aa-raises')\n"
              "def _raises(quick):\n"
              "    raise FloatingPointError('speed [m/s] not finite')\n"
              "@case('ab-passes')\n"
              "def _passes(quick):\n"
              "    return [CaseResult.check('ab-passes', 'error', 0.0, 1.0)]\n"
              "sys.argv = ['icedrift', 'verify', '--quick', '--case', 'aa-raises', '--case', 'ab-passes']\n"
              "main()\n")
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert res.returncode == 1, res.stdout + res.stderr
    assert "Traceback" not in res.stdout + res.stderr
    assert "FAIL aa-raises: raised FloatingPointError: speed [m/s] not finite" in res.stdout.splitlines()[-2]
    assert "ab-passes" in res.stdout
    assert "1 passed, 1 failed: aa-raises" in res.stdout


def test_run_with_a_missing_scene_is_exit_2_naming_the_file(tmp_path):
    missing = tmp_path / "nowhere.toml"
    res = icedrift("run", str(missing), "--out", str(tmp_path / "out"))
    assert res.returncode == 2
    assert "nowhere.toml" in res.stderr
    assert "Traceback" not in res.stderr
    assert not (tmp_path / "out").exists()


def test_ensemble_with_a_missing_scene_is_exit_2_naming_the_file(tmp_path):
    res = icedrift("ensemble", str(tmp_path / "members.toml"), "--out", str(tmp_path / "out"))
    assert res.returncode == 2
    assert "members.toml" in res.stderr
    assert "Traceback" not in res.stderr


@pytest.mark.parametrize("workers", ["0", "-1"])
def test_ensemble_with_fewer_than_one_worker_is_exit_2_naming_the_option(tmp_path, workers):
    """--workers below 1 is refused naming the option, before any input is read and with no
    run folder made; 0 ran on the default worker count and -1 was a dask traceback after
    the ingest (exit 1, "No valid workers found")."""
    from pathlib import Path

    scene = Path(__file__).resolve().parents[2] / "samples" / "liaodong_1999" / "scene.toml"
    res = icedrift("ensemble", str(scene), "--out", str(tmp_path / "out"), "--quiet", "--workers", workers,
                   "--set", "ensemble.members=2", "--set", "duration_hours=1", timeout=300)
    assert res.returncode == 2, res.stdout + res.stderr
    assert res.stderr.strip() == f"icedrift: error: key '--workers': must be at least 1, got {workers}"
    assert not (tmp_path / "out").exists()


def test_run_works_without_importing_dask(tmp_path):
    """``icedrift run`` marks dask absent (xarray would import it only to test arrays):
    the one-hour seed case still writes its products, and dask was never imported."""
    from pathlib import Path

    scene = Path(__file__).resolve().parents[2] / "samples" / "liaodong_1999" / "scene.toml"
    probe = ("import atexit, sys; atexit.register(lambda: print('dask imported:', "
             "sys.modules.get('dask') is not None)); from service.cli import main; main()")
    res = subprocess.run([sys.executable, "-c", probe, "run", str(scene), "--out", str(tmp_path / "run"), "--quiet",
                          "--set", "duration_hours=1", "--set", "physics.rheology=free-drift",
                          "--set", 'output.products=["report.json"]'], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    assert "dask imported: False" in res.stdout
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == ["report.json", "run.json"]


def test_run_that_needs_dask_says_so(monkeypatch, capsys):
    """A forecast that imports dask under ``icedrift run`` (which marks it absent) fails
    with exit 1 and a line naming the guard, not Python's "import of dask halted"."""
    import importlib

    import pytest
    import typer

    from service import cli

    monkeypatch.setitem(sys.modules, "dask", None)
    with pytest.raises(ImportError) as caught:
        importlib.import_module("dask")
    with pytest.raises(typer.Exit) as exited:
        cli._fail(caught.value)
    assert exited.value.exit_code == 1
    assert "needs dask, which `icedrift run` leaves out" in capsys.readouterr().err
