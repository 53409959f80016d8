"""Scenes received over HTTP: validation, path confinement and size limits.

A scene with an ``[ensemble]`` table is an ensemble forecast (forecast.ensemble): the
table is validated with the scene, its reference file is confined like the inputs, its
member count has a limit, and it is part of the deduplication digest.

Input paths resolve under ``ICEDRIFT_DATA_DIR`` (relative paths against it); the
resolved path follows symlinks and ``..``, so neither can lead out of it. Size
limits stop a request from exhausting the machine before any file is read.
"""
from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

from forecast.errors import SceneError
from forecast.scene import Scene, canonical_json, file_digest, input_paths, scene_digest, scene_from_mapping

ENSEMBLE = "ensemble"   # the scene table that makes a submission an ensemble (docs/ensemble.md)

EARTH_RADIUS_M = 6_371_000.0  # mean radius; the estimates below need only a few per cent


class PathEscape(Exception):
    """An input path that resolves outside the data folder (HTTP 403)."""

    def __init__(self, key: str, path: str):
        super().__init__(f"key '{key}': path '{path}' is outside the data directory")
        self.key = key


class LimitExceeded(SceneError):
    """A scene larger than a configured limit (HTTP 422 naming the limit)."""

    def __init__(self, key: str, what: str, value: float, limit_name: str, limit: float):
        super().__init__(key, f"{what} is {value:.6g}, above the limit {limit_name} = {limit:.6g}")
        self.limit_name = limit_name


_PATH_KEYS = (("ice.file", "ice", "file"), ("ice.thickness_file", "ice", "thickness_file"),
              ("forcing.atmosphere", "forcing", "atmosphere"), ("forcing.ocean", "forcing", "ocean"),
              ("forcing.tides", "forcing", "tides"), ("domain.land", "domain", "land"))


def confine(scene: Scene, data_dir: Path, ensemble=None) -> None:
    """Raise PathEscape unless every input file of ``scene`` (and the reference file of
    its ``ensemble`` settings, when given) lies inside ``data_dir``.

    The scene's paths are already absolute; resolving them again follows any symlink,
    so a link inside the data folder pointing out of it is refused too.
    """
    root = Path(data_dir).resolve()
    named = [(key, getattr(getattr(scene, section), field)) for key, section, field in _PATH_KEYS]
    if ensemble is not None:
        named.append((f"{ENSEMBLE}.reference", ensemble.reference))
    for key, value in named:
        if value is None or (key == "domain.land" and value in ("gshhg", "none")):
            continue
        if "\x00" in str(value):   # Path.resolve raises ValueError on a NUL byte
            raise SceneError(key, f"not a usable file path: {value!r}")
        if not Path(value).resolve().is_relative_to(root):
            raise PathEscape(key, value)
    for path in input_paths(scene):
        if not Path(path).resolve().is_relative_to(root):
            raise PathEscape("input", str(path))


def box_area_m2(bbox: tuple[float, float, float, float]) -> float:
    """Area of a lon/lat box on the sphere: R^2 * dlon * (sin(lat_max) - sin(lat_min))."""
    lon_min, lat_min, lon_max, lat_max = bbox
    return (EARTH_RADIUS_M ** 2 * math.radians(lon_max - lon_min)
            * (math.sin(math.radians(lat_max)) - math.sin(math.radians(lat_min))))


def estimates(scene: Scene) -> dict[str, float]:
    """Upper estimates of a scene's size, before any input file is read.

    particles: box area / spacing^2 (every cell ice-covered); output_grid_cells and
    land_raster_cells: the lon/lat product grid and the coast raster; steps: dynamics
    steps; output_times: product times.
    """
    lon_min, lat_min, lon_max, lat_max = scene.domain.bbox
    area = box_area_m2(scene.domain.bbox)
    grid = scene.output.grid_spacing_deg
    # 1e-9 absorbs the rounding of spans that are whole multiples of the spacing (0.3 / 0.05)
    cells = (math.floor((lon_max - lon_min) / grid + 1e-9) + 1) * (math.floor((lat_max - lat_min) / grid + 1e-9) + 1)
    return {
        "particles": area / scene.ice.spacing_metres ** 2,
        "output_grid_cells": float(cells),
        "land_raster_cells": area / scene.domain.land_cell_m ** 2 if scene.domain.land != "none" else 0.0,
        "steps": scene.duration_hours * 3600.0 / scene.numerics.dt_dynamics,
        "output_times": scene.duration_hours / scene.output.interval_hours + 1,
    }


def check_limits(scene: Scene, settings) -> None:
    """Raise LimitExceeded for the first estimate above its ICEDRIFT_MAX_* limit."""
    size = estimates(scene)
    checks = (
        ("duration_hours", "duration_hours", scene.duration_hours, "ICEDRIFT_MAX_DURATION_HOURS",
         settings.max_duration_hours),
        ("ice.spacing_m", "the estimated particle count (box area / spacing^2)", size["particles"],
         "ICEDRIFT_MAX_PARTICLES", settings.max_particles),
        ("output.grid_spacing_deg", "the output grid size (cells)", size["output_grid_cells"],
         "ICEDRIFT_MAX_GRID_CELLS", settings.max_grid_cells),
        ("domain.land_cell_m", "the land raster size (cells)", size["land_raster_cells"],
         "ICEDRIFT_MAX_GRID_CELLS", settings.max_grid_cells),
        ("numerics.dt_dynamics", "the number of dynamics steps", size["steps"],
         "ICEDRIFT_MAX_STEPS", settings.max_steps),
        ("output.interval_hours", "the number of output times", size["output_times"],
         "ICEDRIFT_MAX_OUTPUT_TIMES", settings.max_output_times),
    )
    checks += (("platforms", "the number of platforms", float(len(scene.platforms)), "ICEDRIFT_MAX_PLATFORMS",
                settings.max_platforms),)
    for key, what, value, name, limit in checks:
        if value > limit:
            raise LimitExceeded(key, what, value, name, limit)


def is_ensemble(mapping) -> bool:
    """Whether a (stored or submitted) scene mapping has an ``[ensemble]`` table."""
    return isinstance(mapping, dict) and ENSEMBLE in mapping


def build_ensemble(mapping: dict, data_dir: Path):
    """Validate a scene mapping, ``[ensemble]`` table included when there is one, with
    paths under ``data_dir`` and confined there. Returns (scene, ensemble settings or None)."""
    if is_ensemble(mapping):
        from forecast.ensemble.settings import ensemble_from_mapping

        scene, ensemble = ensemble_from_mapping(mapping, Path(data_dir))
    else:
        scene, ensemble = scene_from_mapping(mapping, Path(data_dir)), None
    confine(scene, data_dir, ensemble)
    return scene, ensemble


def build_scene(mapping: dict, data_dir: Path) -> Scene:
    """Validate ``mapping`` (its ``[ensemble]`` table too) with paths under ``data_dir``
    and confine them there; returns the deterministic scene."""
    return build_ensemble(mapping, data_dir)[0]


def check_ensemble_limits(ensemble, settings) -> None:
    """Raise LimitExceeded when the member count is above ICEDRIFT_MAX_ENSEMBLE_MEMBERS."""
    if ensemble.members > settings.max_ensemble_members:
        raise LimitExceeded(f"{ENSEMBLE}.members", "the member count", float(ensemble.members),
                            "ICEDRIFT_MAX_ENSEMBLE_MEMBERS", settings.max_ensemble_members)


def ensemble_digest(scene: Scene, ensemble) -> str:
    """sha256 over the scene's digest (canonical JSON and input contents), the resolved
    ``[ensemble]`` table and the reference file's content: two submissions deduplicate
    only when they would compute the same products."""
    digest = hashlib.sha256(scene_digest(scene).encode())
    digest.update(b"\nensemble=" + ensemble.model_dump_json().encode())
    if ensemble.reference is not None:
        digest.update(f"\nreference={file_digest(Path(ensemble.reference))}".encode())
    return digest.hexdigest()


def accept(mapping: dict, settings) -> tuple[Scene, dict, str]:
    """Everything a submission goes through: validation, confinement, limits, then the
    digest (which reads the input files). Returns (scene, canonical mapping, digest);
    an ensemble scene's canonical mapping keeps its resolved ``ensemble`` table."""
    scene, ensemble = build_ensemble(mapping, settings.data_dir)
    check_limits(scene, settings)
    canonical = json.loads(canonical_json(scene))
    if ensemble is None:
        return scene, canonical, scene_digest(scene)
    check_ensemble_limits(ensemble, settings)
    canonical[ENSEMBLE] = json.loads(ensemble.model_dump_json())
    return scene, canonical, ensemble_digest(scene, ensemble)


def check_inputs(scene: Scene) -> None:
    """Open the scene's inputs as a run's ingest stage does, then close them. This covers
    the ice grid, the readers with their required variables, the forcing's coverage of the
    run's time window, and the coastline. Bad input is then a 422 at submission, not a
    forecast that fails after the client has started polling. It raises the ingest's
    UserError. The cost is the ingest's: 0.6 s for either sample scene."""
    from forecast.pipeline import ingest

    inputs = ingest(scene)
    inputs.environment.close()


def public_message(message: str, data_dir: Path) -> str:
    """An error message with the server's data folder shown as a relative path."""
    root = str(Path(data_dir).resolve())
    return message.replace(root + "/", "").replace(root, ".")
