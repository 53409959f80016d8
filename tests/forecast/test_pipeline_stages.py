"""Stage callbacks of run_forecast, and ``icedrift run``'s freezing of what each stage
loaded out of the garbage collector's work: the stages in order, the same products, and
no freezing outside a one-shot process."""
from __future__ import annotations

import gc
import io
import json

import netCDF4
import numpy as np
import pytest
from rich.console import Console

from forecast.pipeline import run_forecast
from forecast.runcli import run_cli

from .test_pipeline import FAST, fast_scene, write_scene_folder

STAGES = ["ingest", "seed", "simulate", "products"]


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory):
    return write_scene_folder(tmp_path_factory.mktemp("inputs"))


def _same_netcdf(a, b) -> None:
    with netCDF4.Dataset(a) as x, netCDF4.Dataset(b) as y:
        assert set(x.variables) == set(y.variables)
        for name in x.variables:
            # exact: the garbage collector's timing must not change a value or a mask
            np.testing.assert_array_equal(np.ma.getmaskarray(x[name][:]), np.ma.getmaskarray(y[name][:]))
            np.testing.assert_array_equal(np.ma.filled(x[name][:], 0), np.ma.filled(y[name][:], 0))


def test_stages_in_order_and_freezing_between_them_changes_no_product(scene_dir, tmp_path):
    plain = run_forecast(fast_scene(scene_dir), tmp_path / "plain")
    seen = []

    def freeze(stage):
        seen.append(stage)
        gc.freeze()

    try:
        frozen = run_forecast(fast_scene(scene_dir), tmp_path / "frozen", on_stage=freeze)
    finally:
        gc.unfreeze()
    assert seen == STAGES
    for name in ("particles.nc", "fields.nc"):
        _same_netcdf(plain.products[name], frozen.products[name])
    for name in ("report.json", "particles.geojson", "ice_edge.geojson"):
        assert json.loads(plain.products[name].read_text()) == json.loads(frozen.products[name].read_text())


@pytest.mark.parametrize("one_shot", [False, True])
def test_run_cli_freezes_only_in_a_one_shot_process(scene_dir, tmp_path, one_shot):
    before = gc.get_freeze_count()
    try:
        code = run_cli(scene_dir / "scene.toml", tmp_path, FAST, Console(file=io.StringIO()), show_progress=False,
                       one_shot=one_shot)
        frozen = gc.get_freeze_count()
    finally:
        gc.unfreeze()
    assert code == 0
    assert (tmp_path / "report.json").is_file()
    if one_shot:
        assert frozen > before
    else:
        assert frozen == before
