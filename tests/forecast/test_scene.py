"""Scene loading: TOML, overrides, unknown keys, path resolution, canonical identity."""
from __future__ import annotations

import json
import math
from datetime import datetime, timezone
from pathlib import Path

import pytest

from forecast.errors import SceneError
from forecast.scene import (
    PRODUCT_NAMES, canonical_json, describe_settings, input_paths, load_scene,
    scene_digest, scene_from_mapping, steps,
)

MINIMAL = """
name = "test-scene"
start = 1999-02-08T06:00:00Z
duration_hours = 6

[domain]
bbox = [121.0, 40.0, 122.5, 41.0]

[ice]
file = "ice.nc"

[forcing]
atmosphere = "atmosphere.nc"
tides = "sub/tides.nc"

[[platforms]]
name = "JZ20-2"
lon = 121.8
lat = 40.5
width_m = 1.5
"""


@pytest.fixture
def scene_file(tmp_path: Path) -> Path:
    (tmp_path / "sub").mkdir()
    for name, content in (("ice.nc", b"ice"), ("atmosphere.nc", b"air"), ("sub/tides.nc", b"tide")):
        (tmp_path / name).write_bytes(content)
    path = tmp_path / "scene.toml"
    path.write_text(MINIMAL)
    return path


def test_defaults_filled_and_paths_resolved(scene_file):
    scene = load_scene(scene_file)
    assert scene.start == datetime(1999, 2, 8, 6, tzinfo=timezone.utc)
    assert scene.physics.rheology == "viscous-plastic"
    assert scene.physics.ice_strength == 1.0e4
    assert scene.numerics.dt_dynamics == 60.0 and scene.numerics.rheology_method == "mevp"
    assert scene.ice.spacing_metres == 2000.0
    assert Path(scene.forcing.tides) == (scene_file.parent / "sub" / "tides.nc").resolve()
    assert scene.forcing.ocean is None
    assert [p.name for p in input_paths(scene)] == ["ice.nc", "atmosphere.nc", "tides.nc"]
    assert set(scene.output.products) == set(PRODUCT_NAMES)
    assert steps(scene, scene.duration_hours) == 360


def test_overrides_parse_toml_values(scene_file):
    scene = load_scene(scene_file, ["duration_hours=3", "physics.rheology=free-drift",
                                    "physics.thermodynamics=false", "platforms.0.width_m=12",
                                    'output.products=["fields.nc"]'])
    assert scene.duration_hours == 3.0
    assert scene.physics.rheology == "free-drift"
    assert scene.physics.thermodynamics is False
    assert scene.platforms[0].width_m == 12.0
    assert scene.output.products == ["fields.nc", "run.json"]


@pytest.mark.parametrize("override, key_text", [
    ("physics.foo=1", "unknown key 'physics.foo'"),
    ("bogus=1", "unknown key 'bogus'"),
    ("platforms.0.colour=1", "unknown key 'platforms.0.colour'"),
    ("physics.rheology=elastic", "key 'physics.rheology'"),
    ("physics.air_drag=-1", "key 'physics.air_drag'"),
    ("numerics.dt_thermodynamics=90", "dt_thermodynamics must be a whole multiple"),
    ("duration_hours=0.01", "not a whole number of dynamics steps"),
    ("domain.bbox=[122.0, 40.0, 121.0, 41.0]", "key 'domain.bbox'"),
    ("output.products=[\"movie.mp4\"]", "unknown product"),
    ("physics.air_drag=nan", "key 'physics.air_drag'"),
    ("physics.ocean_heat_flux=-10", "key 'physics.ocean_heat_flux'"),   # the column models need F_w >= 0
    ("platforms.3.width_m=1", "no list item 3"),
    ("platforms.0.lon=125.0", "platforms.0 (JZ20-2) at 125.0, 40.5 lies outside domain.bbox"),
])
def test_bad_scenes_name_the_key(scene_file, override, key_text):
    with pytest.raises(SceneError) as info:
        load_scene(scene_file, [override])
    assert key_text in str(info.value)


@pytest.mark.parametrize("bbox, message", [
    ("[122.0, 40.0, 121.0, 41.0]", "key 'domain.bbox': longitudes must satisfy -180 <= lon_min < lon_max <= 360 "
                                   "(got [122.0, 40.0, 121.0, 41.0])"),
    ("[121.0, 40.0, 122.5, 91.0]", "key 'domain.bbox': latitudes must satisfy -90 <= lat_min < lat_max <= 90 "
                                   "(got [121.0, 40.0, 122.5, 91.0])"),
    ("[121.0, 40.0, 122.5]", "key 'domain.bbox': needs four numbers (lon_min, lat_min, lon_max, lat_max), not 3 "
                             "(got [121.0, 40.0, 122.5])"),
])
def test_a_bad_bbox_is_named_once_with_its_value(scene_file, bbox, message):
    """One message, the value shown once (it was shown twice, once as a tuple), and three
    numbers are not 'domain.bbox.3: required key is missing'."""
    with pytest.raises(SceneError) as info:
        load_scene(scene_file, [f"domain.bbox={bbox}"])
    assert str(info.value) == f"{scene_file}: {message}"


@pytest.mark.parametrize("overrides", [["physics.water_drag=1e-12"], ["physics.water_drag=1e-300"],
                                       ["physics.air_drag=0.01", "physics.air_density=2.0"]])
def test_drag_coefficients_that_make_free_drift_too_fast_are_refused(scene_file, overrides):
    """Each value within its own bounds, but together a free-drift wind factor
    sqrt(rho_a C_a / (rho_w C_w)) of 5.9 % (C_a = 0.01, rho_a = 2) to 1e+150 %: the seed case
    drifted at 2.8 m/s (C_w = 1e-12) and 15 m/s (1e-300), with no error."""
    with pytest.raises(SceneError) as info:
        load_scene(scene_file, overrides)
    message = str(info.value)
    assert "physics.air_drag" in message and "physics.water_drag" in message and "% of the wind speed" in message


def test_the_wind_factor_limit_is_the_analytic_free_drift():
    """At the limit, the analytic steady free drift without Coriolis (PHYSICS.md section 5
    case 1) is MAX_WIND_FACTOR of the wind; the defaults give 1.66 %, as PHYSICS.md says."""
    from forecast.scene import MAX_WIND_FACTOR, Physics
    from forecast.verify.dynamics_common import free_drift_steady

    defaults = Physics()
    u, v = free_drift_steady(40.0, 0.0, 0.3, 0.0)
    # 1.66 % is PHYSICS.md's rounding of sqrt(1.3 x 1.2e-3 / (1026 x 5.5e-3)) = 1.6626 %
    assert math.hypot(u, v) / 40.0 == pytest.approx(0.0166, abs=5e-5)
    at_limit = defaults.air_density * defaults.air_drag / (defaults.water_density * MAX_WIND_FACTOR ** 2)
    Physics(water_drag=at_limit * (1.0 + 1e-9))    # just inside: accepted
    with pytest.raises(ValueError, match="physics.water_drag"):
        Physics(water_drag=at_limit * (1.0 - 1e-6))
    u, v = free_drift_steady(40.0, 0.0, 0.3, 0.0, water_drag=at_limit)
    # the analytic speed at the limit: 5 % of 40 m/s to rounding (the formula is exact)
    assert math.hypot(u, v) == pytest.approx(MAX_WIND_FACTOR * 40.0, rel=1e-12)


def test_missing_required_key_and_bad_toml(scene_file, tmp_path):
    text = MINIMAL.replace('file = "ice.nc"', "")
    bad = tmp_path / "missing.toml"
    bad.write_text(text)
    with pytest.raises(SceneError, match=r"key 'ice.file': required key is missing"):
        load_scene(bad)
    broken = tmp_path / "broken.toml"
    broken.write_text("name = ")
    with pytest.raises(SceneError, match="not valid TOML"):
        load_scene(broken)
    with pytest.raises(SceneError, match="cannot read scene file"):
        load_scene(tmp_path / "absent.toml")


def test_mapping_equals_toml_and_digest_tracks_inputs(scene_file):
    from_toml = load_scene(scene_file)
    data = json.loads(canonical_json(from_toml))
    from_json = scene_from_mapping(data, Path("/elsewhere"))
    assert canonical_json(from_json) == canonical_json(from_toml)
    first = scene_digest(from_toml)
    assert first == scene_digest(from_json)
    (scene_file.parent / "atmosphere.nc").write_bytes(b"other wind")
    assert scene_digest(from_toml) != first, "the digest must change when an input file's content changes"
    changed = load_scene(scene_file, ["physics.air_drag=1.3e-3"])
    assert scene_digest(changed) != scene_digest(from_toml)


@pytest.mark.parametrize("override, key, hint", [
    ('forcing.tides="sub/tide.nc"', "forcing.tides", ""),
    ('ice.thickness_file="cmems.nc"', "ice.thickness_file", ""),
    ('domain.land="gshhs"', "domain.land", '; domain.land is "gshhg", "none" or the path of a NetCDF land mask'),
])
def test_a_missing_input_file_names_the_key_that_gave_it(scene_file, override, key, hint):
    """A missing file names its path and the scene key, so that a misspelt keyword of
    domain.land ("gshhs", read as a file name) is recognisable as one."""
    from forecast.errors import InputError

    scene = load_scene(scene_file, [override])
    missing = scene_file.parent / override.split('"')[1]
    with pytest.raises(InputError) as info:
        scene_digest(scene)
    assert str(info.value) == f"{missing}: cannot read: No such file or directory (given by {key}){hint}"


def test_naive_start_is_utc(scene_file):
    data = json.loads(canonical_json(load_scene(scene_file)))
    data["start"] = "1999-02-08T06:00:00"
    scene = scene_from_mapping(data, scene_file.parent)
    assert scene.start.tzinfo is not None and scene.start.utcoffset().total_seconds() == 0


def test_every_setting_is_documented():
    rows = describe_settings()
    assert len(rows) > 50
    assert all(r["description"] for r in rows), [r["key"] for r in rows if not r["description"]]


def test_configuration_doc_is_generated_from_the_fields():
    from forecast.scene import settings_markdown

    doc = (Path(__file__).resolve().parents[2] / "docs" / "configuration.md").read_text()
    assert settings_markdown() in doc, "docs/configuration.md is stale: regenerate it from settings_markdown()"
