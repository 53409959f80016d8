"""Platform ice-risk assessment: arrival, extremes, loads, vibration check, risk level.

Thresholds (documented in docs/products.md):
- ice is present at the site when the SPH concentration there is >= 0.15 (the ice-edge
  convention, PHYSICS.md section 8); first arrival is the first output time with ice;
  hours with ice: each output time stands for the hours of the run nearer to it than to
  any other output time (half the spacing to each neighbour, the first and last only
  inwards), summed over the times with ice, so ice at every output time gives the run's
  duration whatever output.interval_hours is;
- the load ratio r is the forecast load at the largest floe thickness seen with ice,
  over the design load (``design_load_mn``, or the same formula at ``design_thickness_m``);
- risk level: none (no ice arrives), low (r < 0.5), moderate (0.5 <= r < 0.8),
  high (0.8 <= r < 1.0), severe (r >= 1.0);
- cones with a natural frequency f_n: ice-induced vibration is flagged when f_n lies
  within +-20% of the break-frequency band v/(K_max h) .. v/(K_min h) (K = 4-7) at any
  time with ice; a flag raises the level to at least "high".
"""
from __future__ import annotations

import numpy as np

from forecast.risk.loads import LoadEstimate, break_frequency, cone_bending, iso19906_vertical, korzhavin
from forecast.risk.site import SiteSeries

ICE_PRESENT = 0.15          # 1, concentration at the site that counts as ice arriving
LEVELS = ("none", "low", "moderate", "high", "severe")
RATIO_BOUNDS = (0.5, 0.8, 1.0)   # r at which the level steps up from low
VIBRATION_MARGIN = 0.2      # 1, relative distance of f_n to the break-frequency band that flags vibration
BREAK_FACTOR_RANGE = (4.0, 7.0)


def design_load(platform, thickness_m: float, ice_density: float, water_density: float) -> LoadEstimate:
    """The platform's governing load formula at ``thickness_m``."""
    if platform.structure == "cone":
        top = platform.cone_top_diameter_m if platform.cone_top_diameter_m is not None else 0.5 * platform.width_m
        return cone_bending(thickness_m, platform.width_m, top, platform.cone_angle_deg, platform.ice_cone_friction,
                            platform.flexural_strength_mpa, platform.ice_elastic_modulus_gpa, water_density,
                            ice_density)
    return iso19906_vertical(thickness_m, platform.width_m, platform.reference_strength_mpa)


def risk_level(ratio: float | None, ice_arrives: bool, vibration: bool) -> str:
    if not ice_arrives:
        return "none"
    level = 1 + sum(ratio >= bound for bound in RATIO_BOUNDS)
    if vibration:
        level = max(level, LEVELS.index("high"))
    return LEVELS[level]


def hours_with_ice(times: list[str], present) -> float:
    """Hours of the run represented by the output times with ice (see the module docstring).

    ``times``: ISO 8601 UTC text, increasing; ``present``: one flag per time."""
    if len(times) < 2:
        return 0.0
    hours = np.array([t.rstrip("Z") for t in times], "datetime64[s]").astype(np.int64) / 3600.0
    edges = np.concatenate([hours[:1], 0.5 * (hours[1:] + hours[:-1]), hours[-1:]])
    return float(np.sum(np.diff(edges)[np.asarray(present, bool)]))


def _max(values, where) -> float | None:
    chosen = np.asarray(values, float)[where]
    chosen = chosen[np.isfinite(chosen)]
    return float(chosen.max()) if chosen.size else None


def assess_platform(platform, series: SiteSeries, ice_density: float, water_density: float) -> dict:
    """The report entry of one platform."""
    present = np.asarray(series.concentration) >= ICE_PRESENT
    arrives = bool(np.any(present))
    entry = {"name": platform.name, "lon": platform.lon, "lat": platform.lat, "structure": platform.structure,
             "width_m": platform.width_m, "design_thickness_m": platform.design_thickness_m,
             "ice_threshold_concentration": ICE_PRESENT,
             "first_arrival": series.times[int(np.argmax(present))] if arrives else None,
             "hours_with_ice": hours_with_ice(series.times, present),
             "max_concentration": float(np.nanmax(series.concentration)) if len(series.times) else 0.0,
             "max_thickness_m": _max(series.floe_thickness, present),
             "max_drift_speed_m_s": _max(series.speed, present),
             "series": {"time": series.times,
                        "concentration": [round(float(v), 6) for v in series.concentration],
                        "thickness_m": [None if not np.isfinite(v) else round(float(v), 6)
                                        for v in series.floe_thickness],
                        "drift_speed_m_s": [None if not np.isfinite(v) else round(float(v), 6)
                                            for v in series.speed]}}
    thickness = entry["max_thickness_m"] or 0.0
    load = design_load(platform, thickness, ice_density, water_density)
    design = (platform.design_load_mn if platform.design_load_mn is not None
              else design_load(platform, platform.design_thickness_m, ice_density, water_density).force_mn)
    cross = korzhavin(thickness, platform.width_m, platform.crushing_strength_mpa)
    ratio = load.force_mn / design if design > 0 else 0.0
    vibration = None
    if platform.structure == "cone" and platform.natural_frequency_hz is not None:
        vibration = _vibration(platform, series, present)
    entry.update({
        "load": load.as_dict(), "load_cross_check": cross.as_dict(),
        "design_load_mn": design, "design_load_source": "given" if platform.design_load_mn is not None
        else f"{load.method} at design_thickness_m", "load_ratio": ratio,
        "ice_induced_vibration": vibration,
        "risk_level": risk_level(ratio, arrives, bool(vibration and vibration["flagged"]))})
    return entry


def _vibration(platform, series: SiteSeries, present) -> dict:
    f_n = platform.natural_frequency_hz
    worst = None
    speed = series.speed
    for k in np.flatnonzero(present):
        h, v = series.floe_thickness[k], speed[k]
        if not (np.isfinite(h) and np.isfinite(v)) or h <= 0:
            continue
        low = break_frequency(v, h, BREAK_FACTOR_RANGE[1])
        high = break_frequency(v, h, BREAK_FACTOR_RANGE[0])
        nominal = break_frequency(v, h, platform.break_length_factor)
        distance = max(low - f_n, f_n - high, 0.0) / f_n
        if worst is None or distance < worst["relative_distance"]:
            worst = {"time": series.times[k], "break_frequency_hz": nominal, "band_hz": [low, high],
                     "relative_distance": distance}
    if worst is None:
        return {"natural_frequency_hz": f_n, "flagged": False, "closest": None, "margin": VIBRATION_MARGIN}
    return {"natural_frequency_hz": f_n, "flagged": bool(worst["relative_distance"] <= VIBRATION_MARGIN),
            "closest": worst, "margin": VIBRATION_MARGIN, "formula": "f = v / (K h), K = 4-7"}
