"""Ensemble products from hand-made member results: mean, spread, probability, platform
probabilities and quantiles, and the CF file read back."""
from datetime import datetime, timezone

import numpy as np
import pytest
import xarray as xr

from forecast.ensemble.member import MemberResult, PlatformSeries
from forecast.ensemble.products import ensemble_fields, platform_products, write_ensemble_fields


def _member(member, siconc, sithick, arrival, load, level="low"):
    shape = np.shape(siconc)
    water = np.ones(shape[1:], bool)
    water[0, 0] = False
    fields = {"siconc": np.asarray(siconc, np.float32), "sithick": np.asarray(sithick, np.float32),
              "sivol": np.asarray(siconc, np.float32) * np.nan_to_num(np.asarray(sithick, np.float32))}
    for values in fields.values():
        values[:, ~water] = np.nan
    concentration = np.zeros(shape[0])
    if arrival is not None:
        concentration[arrival:] = 0.5
    series = PlatformSeries("P1", concentration, np.where(concentration > 0, 0.3 + 0.1 * member, np.nan), arrival,
                            0.0 if arrival is None else 0.3 + 0.1 * member, load, level)
    return MemberResult(member, np.arange(shape[0], dtype=float), np.array([40.0, 40.1]), np.array([121.0, 121.1]),
                        np.full(shape[1:], 4.0e6), water, fields, [series])


def _three():
    nan = np.nan
    c = [[[[0.0, 0.1], [0.9, 0.2]]] * 3, [[[0.0, 0.3], [0.5, 0.0]]] * 3, [[[0.0, 0.0], [1.0, 0.4]]] * 3]
    h = [[[[nan, 0.2], [0.6, 0.2]]] * 3, [[[nan, 0.4], [0.3, nan]]] * 3, [[[nan, nan], [0.9, 0.5]]] * 3]
    return [_member(0, c[0], h[0], 1, 1.0, "low"), _member(1, c[1], h[1], 2, 2.0, "moderate"),
            _member(2, c[2], h[2], None, 0.0, "none")]


def test_mean_spread_probability_by_hand():
    fields = ensemble_fields(_three())
    v = {k: a[0] for k, a in fields.values.items()}
    assert np.isnan(v["siconc_mean"][0, 0])                          # land
    assert v["siconc_mean"][0, 1] == pytest.approx(0.4 / 3, rel=1e-6)   # float32 inputs: 1e-6
    assert v["siconc_spread"][0, 1] == pytest.approx(np.std([0.1, 0.3, 0.0], ddof=1), rel=1e-6)
    # a mean of 3 booleans is (count) / 3 in float64, as 1 / 3 is: exact under approx's default rel 1e-6
    assert v["ice_probability"][0, 1] == pytest.approx(1 / 3)         # only 0.3 is above 0.15
    assert v["ice_probability"][1, 0] == 1.0
    assert v["ice_probability"][1, 1] == pytest.approx(2 / 3)         # 0.2 and 0.4 (0.0 is not)
    # floe thickness over the members with ice: (0.2, 0.4) in cell (0, 1), (0.2, 0.5) in (1, 1)
    assert v["sithick_mean"][0, 1] == pytest.approx(0.3, rel=1e-6)
    assert v["sithick_spread"][0, 1] == pytest.approx(np.std([0.2, 0.4], ddof=1), rel=1e-6)
    assert v["sithick_mean"][1, 0] == pytest.approx(0.6, rel=1e-6)
    one = ensemble_fields(_three()[:1]).values
    assert np.all(one["siconc_spread"][np.isfinite(one["siconc_spread"])] == 0.0)


def test_platform_probabilities_and_quantiles():
    class Platform:
        name, lon, lat, structure = "P1", 121.0, 40.0, "vertical"

    class Scene:
        start = datetime(1999, 2, 8, 6, tzinfo=timezone.utc)
        platforms = [Platform()]

    entry, = platform_products(_three(), Scene(), [0.0, 0.5, 1.0])
    # arrivals at output index 1, 2 and never: P(arrived by t) = 0, 1/3, 2/3
    # the series are rounded to 6 decimals: abs 1e-6
    assert entry["series"]["probability_arrived"] == pytest.approx([0.0, 1 / 3, 2 / 3], abs=1e-6)
    assert entry["series"]["probability_ice"] == pytest.approx([0.0, 1 / 3, 2 / 3], abs=1e-6)
    # means of 3 booleans and the median of (0.3, 0.4, 0.0), a whole index: exact under approx's default rel 1e-6
    assert entry["probability_of_arrival"] == pytest.approx(2 / 3)
    assert entry["load_mn"] == {"q0": 0.0, "q0.5": 1.0, "q1": 2.0}
    assert entry["max_thickness_m"]["q0.5"] == pytest.approx(0.3)
    assert entry["risk_level_probability"]["none"] == pytest.approx(1 / 3)
    assert entry["series"]["time"][1] == "1999-02-08T07:00:00Z"
    # thickness at the site at the last time: 0.3 (member 0), 0.4 (member 1), 0 (no ice)
    # the median of three values is the middle one, rounded to 6 decimals: exact under approx's default rel 1e-6
    assert entry["series"]["thickness_m_quantiles"]["q0.5"][2] == pytest.approx(0.3)


def test_written_file_is_cf_and_reads_back(tmp_path):
    fields = ensemble_fields(_three())
    path = write_ensemble_fields(tmp_path / "ensemble_fields.nc", fields, "1999-02-08 06:00:00",
                                 {"Conventions": "CF-1.8", "title": "test"})
    assert not (tmp_path / "ensemble_fields.nc.part").exists()
    with xr.open_dataset(path) as ds:
        assert str(ds.time.values[1]) .startswith("1999-02-08T07:00")
        assert ds.siconc_mean.attrs["standard_name"] == "sea_ice_area_fraction"
        assert ds.siconc_spread.attrs["cell_methods"] == "realization: standard_deviation"
        assert ds.attrs["realization_count"] == 3
        assert float(ds.ice_probability[0, 1, 0]) == 1.0
        assert np.isnan(float(ds.siconc_mean[0, 0, 0]))


def test_range_and_fill_attributes_have_the_variable_type(tmp_path):
    """CF 2.5.1 / Appendix A: _FillValue, valid_min and valid_max are of the data
    variable's type (float32 here), read back through netCDF4."""
    import netCDF4

    fields = ensemble_fields(_three())
    path = write_ensemble_fields(tmp_path / "ensemble_fields.nc", fields, "1999-02-08 06:00:00",
                                 {"Conventions": "CF-1.8", "title": "test"})
    checked = 0
    with netCDF4.Dataset(path) as nc:
        for var in nc.variables.values():
            for attr in ("_FillValue", "valid_min", "valid_max", "valid_range"):
                if attr in var.ncattrs():
                    assert np.asarray(var.getncattr(attr)).dtype == var.dtype, f"{var.name}:{attr}"
                    checked += 1
    assert checked >= 2 * len(fields.values) + 1, "a fill and a valid_min per field, ice_probability's valid_max"
