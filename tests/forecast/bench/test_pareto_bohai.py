"""The Bohai storm entry of forecast.bench.pareto: its configurations are valid scenes and
its reference is the most converged of them (the runs themselves take minutes each:
docs/bench/bohai-pareto.md)."""
import pytest

from forecast.bench import discover
from forecast.bench import pareto
from forecast.scene import load_scene

BOHAI = pareto.SCENES["bohai"][0]


def _scene(sets):
    return load_scene(BOHAI, ["duration_hours=1", *pareto.BOHAI_COMMON, *sets])


def _reference():
    return _scene(pareto.REFERENCE_SETS + pareto.BOHAI_REFERENCE)


def test_every_bohai_configuration_is_a_valid_scene_with_distinct_settings():
    names = [v.name for v in pareto.BOHAI_VARIANTS]
    assert len(set(names)) == len(names) and "default" in names
    numerics = []
    for variant in pareto.BOHAI_VARIANTS:
        scene = _scene(variant.sets)          # raises on a bad key, value or dt divisibility
        assert scene.output.interval_hours == 1.0
        numerics.append((scene.numerics.model_dump_json(), scene.physics.model_dump_json()))
    # two rows with the same settings would be one point of the table twice
    assert len(set(numerics)) == len(numerics)


def test_bohai_reference_is_the_most_converged_configuration():
    ref = _reference().numerics
    assert ref.step_factor_cap() == 1 and ref.coarsening_cap() == 1          # fixed steps
    assert ref.mevp_stopping == "error" and ref.kernel == "gaussian" and ref.gradient_correction
    assert ref.thermodynamics_model == "multi-layer"
    for variant in pareto.BOHAI_VARIANTS:
        num = _scene(variant.sets).numerics
        assert ref.dt_dynamics <= num.dt_dynamics / 2, variant.name
        assert ref.dt_thermodynamics <= num.dt_thermodynamics, variant.name
        if num.mevp_stopping == "error":
            assert ref.mevp_error_bound() <= num.mevp_error_bound(), variant.name
        assert ref.mevp_max_iterations >= num.mevp_max_iterations, variant.name


def test_bohai_explicit_sets_override_the_scene_numerics():
    sets = pareto.bohai_sets(300.0, "numerics.mevp_error_tolerance=2e-4", kernel="wendland")
    num = _scene(sets).numerics
    assert (num.dt_dynamics, num.dt_thermodynamics, num.kernel) == (300.0, 600.0, "wendland")
    assert num.step_factor_cap() == 1 and num.mevp_error_bound() == 2e-4
    num = _scene(pareto.bohai_sets(900.0, adaptive=True)).numerics
    # 900 s does not divide the scene's 600 s column step: the thermodynamics follow the base step
    assert num.dt_thermodynamics == 900.0 and num.step_factor_cap() == 4


def test_scene_names_are_checked():
    assert pareto.scene_variants("bohai", 3.0) is pareto.BOHAI_VARIANTS
    assert pareto.scene_variants("seed", 96.0) is pareto.SEED_96H_VARIANTS
    assert pareto.scene_variants("seed", 6.0) is pareto.SEED_VARIANTS
    with pytest.raises(ValueError, match="unknown pareto scene 'bohia'"):
        pareto.scene_variants("bohia", 3.0)
    with pytest.raises(ValueError, match="unknown pareto scene 'bohia'"):
        pareto.scene_pareto("bohia", 1.0, ())


def test_quick_bohai_bench_is_registered():
    benches = discover()
    assert benches["pareto-bohai"] is pareto.bohai_benchmark
    quick = [v.name for v in pareto.BOHAI_QUICK_VARIANTS]
    assert "default" in quick and set(quick) <= {v.name for v in pareto.BOHAI_VARIANTS}
