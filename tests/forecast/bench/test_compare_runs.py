"""forecast.bench.compare_runs: identical products, a changed value, NaN and a missing variable."""
import netCDF4
import numpy as np

from forecast.bench.compare_runs import compare_runs, main


def _write(folder, product="fields.nc", thickness=None, extra=True):
    folder.mkdir(parents=True, exist_ok=True)
    with netCDF4.Dataset(folder / product, "w") as nc:
        nc.createDimension("x", 4)
        var = nc.createVariable("sea_ice_thickness", "f8", ("x",), fill_value=np.nan)
        var[:] = np.array([0.1, np.nan, 0.3, 0.4]) if thickness is None else thickness
        ids = nc.createVariable("particle", "i4", ("x",))
        ids[:] = np.arange(4)
        if extra:
            nc.createVariable("time", "f8", ("x",))[:] = np.arange(4.0) * 3600.0
        nc.history = f"written to {folder}"      # attributes are not compared


def test_identical_runs_including_nan(tmp_path):
    _write(tmp_path / "a")
    _write(tmp_path / "b")
    result = compare_runs(tmp_path / "a", tmp_path / "b", ("fields.nc",))
    assert result.identical and result.compared == 3
    assert main([str(tmp_path / "a"), str(tmp_path / "b"), "fields.nc"]) == 0


def test_a_changed_value_is_reported_with_its_size(tmp_path):
    _write(tmp_path / "a")
    _write(tmp_path / "b", thickness=np.array([0.1, np.nan, 0.3 + 1e-15, 0.4]))   # one last-bit change
    result = compare_runs(tmp_path / "a", tmp_path / "b", ("fields.nc",))
    assert not result.identical
    largest = result.differing["fields.nc"]["sea_ice_thickness"]
    assert 0.0 < largest < 1e-14
    assert "particle" not in result.differing["fields.nc"]
    assert main([str(tmp_path / "a"), str(tmp_path / "b"), "fields.nc"]) == 1


def test_missing_variable_or_product(tmp_path, capsys):
    _write(tmp_path / "a")
    _write(tmp_path / "b", extra=False)
    result = compare_runs(tmp_path / "a", tmp_path / "b", ("fields.nc", "particles.nc"))
    assert "fields.nc:time" in result.missing and "particles.nc (both)" in result.missing
    assert main([str(tmp_path / "a"), str(tmp_path / "b"), "fields.nc"]) == 2
    assert "missing on one side: fields.nc:time" in capsys.readouterr().out
