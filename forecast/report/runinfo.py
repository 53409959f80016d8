"""run.json: what a run did, for people and machines (shared CONTRACT.md "Products").

The resolved scene (every default filled), the input files' digests and which file and
variable served each forcing, the physics that ran and what was skipped with the reason,
what was parameterised, warnings, timings, the numerical bookkeeping and the versions.
"""
from __future__ import annotations

import platform
from importlib import metadata

PACKAGES = ("icedrift", "numpy", "numba", "scipy", "xarray", "netCDF4", "pyproj", "shapely", "matplotlib",
            "pydantic", "pyTMD")


def software_versions() -> dict[str, str]:
    versions = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


def parallel_record() -> dict:
    """The threading layer and thread count the run's kernels used (solver/__init__.py
    chooses tbb, or workqueue with the reason), for comparing run times between runs."""
    import numba

    import solver

    try:
        layer = numba.threading_layer()
    except ValueError:  # no parallel kernel was launched in this process
        layer = f"{numba.config.THREADING_LAYER} (no parallel kernel launched)"
    return {"threading_layer": layer, "threads": numba.get_num_threads(),
            "tbb_fallback_reason": solver.THREADING_LAYER_FALLBACK}


def physics_record(scene, inputs, book) -> dict[str, dict]:
    """Each physics term: ran (with how) or skipped (with why)."""
    from forecast.scene import applied_turning_angle

    phys, num = scene.physics, scene.numerics
    theta_w = applied_turning_angle(scene)
    has_water = scene.forcing.ocean is not None or scene.forcing.tides is not None

    def ran(how):
        return {"status": "ran", "how": how}

    def skipped(why):
        return {"status": "skipped", "why": why}

    record = {
        "coriolis": ran("f = 2 Omega sin(lat) per particle") if phys.coriolis else skipped("physics.coriolis = false"),
        "air_stress": ran(f"quadratic drag, C_a = {phys.air_drag}, rho_a = {phys.air_density}"),
        "water_stress": ran(f"quadratic drag, C_w = {phys.water_drag}, theta_w = {theta_w} deg"
                            + (" (the scene's angle mirrored: southern hemisphere)"
                               if theta_w != phys.water_turning_angle_deg else "")
                            + ("" if has_water else "; still water (no forcing.ocean or forcing.tides)")),
        "sea_surface_tilt": (skipped("physics.tilt = none") if phys.tilt == "none" else
                             ran("from currents: dU_w/dt + f k x U_w" if phys.tilt == "from-currents"
                                 else "from the sea-surface-height gradient")),
        "internal_stress": (skipped('physics.rheology = "free-drift"') if phys.rheology == "free-drift" else
                            ran(f"Hibler viscous-plastic by {num.rheology_method}, P0 = {phys.ice_strength} N/m2, "
                                f"C = {phys.strength_concentration_exponent}, e = {phys.ellipse_ratio}, "
                                f"replacement pressure {phys.replacement_pressure}")),
        "tides": (ran(f"harmonic constants from {scene.forcing.tides}") if scene.forcing.tides
                  else skipped("no forcing.tides")),
        "ocean_currents": (ran(f"from {scene.forcing.ocean}") if scene.forcing.ocean else skipped("no forcing.ocean")),
        "thermodynamics": (ran(f"{num.thermodynamics_model} column model every {num.dt_thermodynamics:g} s, "
                               f"F_w = {phys.ocean_heat_flux} W/m2") if phys.thermodynamics
                           else skipped("physics.thermodynamics = false")),
    }
    if phys.thermodynamics:
        record["parameterised_forcing"] = {"status": "ran" if book.parameterised else "skipped",
                                           "what": list(book.parameterised),
                                           "why": "absent from the atmosphere file" if book.parameterised
                                           else "every radiation and humidity input was given"}
    return record
