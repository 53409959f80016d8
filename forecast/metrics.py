"""Forecast error measures against a reference (shared PHYSICS.md section 8).

Used by ``icedrift bench pareto`` to compare a cheap configuration with a converged
reference run, and usable for verification against observations.

- :func:`rms_error`: root-mean-square difference of two gridded fields that are zero
  without ice (concentration, mean thickness) over the cells where either holds ice.
- :func:`rms_error_defined`: the same for fields that are undefined without ice (floe
  thickness, ice velocity: NaN below the product's ice-present concentration), over the
  cells where both are defined.
- :func:`iiee`: the integrated ice-edge error of Goessling et al. (2016, GRL 43, 1642),
  IIEE = O + U with O = integral of max(c_f - c_t, 0) dA and U = integral of
  max(c_t - c_f, 0) dA, where c = 1 where the concentration exceeds the threshold
  (0.15) and 0 elsewhere.
- :func:`cell_areas`: areas of a regular lat-lon grid's cells on the sphere.
- :func:`great_circle_km` and :func:`endpoint_error_km`: trajectory end-point error.
- :func:`series_rms`: error of a platform-site time series.
- :func:`integrated_ice_edge_error`: the IIEE with cell areas in m2, also split into the
  absolute extent error AEE = |O - U| and the misplacement error ME = IIEE - AEE; NaN
  cells (land, missing) are skipped.
- :func:`spatial_probability_score`: SPS = sum a_g (P_f - O_t)^2 (Goessling and Jung
  2018), km2, with P_f the fraction of members above the threshold; for one member it
  equals the IIEE.
- :func:`drift_error_km_per_day`: mean great-circle position error over the lead time
  (neXtSIM-F reaches about 3 km/day for days 1-3).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

EARTH_RADIUS_KM = 6371.0088  # km, IUGG mean Earth radius R1
ICE_EDGE_CONCENTRATION = 0.15  # 1, the ice-edge threshold of Goessling et al. (2016)


def _as_ice(field: np.ndarray) -> np.ndarray:
    """A field with NaN (no ice written, or a masked cell) read as 0."""
    values = np.asarray(field, dtype=np.float64)
    return np.where(np.isfinite(values), values, 0.0)


def rms_error(field: np.ndarray, reference: np.ndarray, water: np.ndarray | None = None) -> float:
    """sqrt(mean((f - r)^2)) over the cells where f or r is non-zero (NaN counts as no ice).

    field, reference: arrays of the same shape (any leading time axis).
    water: optional boolean mask of the cells to consider (broadcast against the fields).
    Returns 0 when neither field has ice anywhere. Raises ValueError on a shape mismatch.
    """
    f = np.asarray(field, dtype=np.float64)
    r = np.asarray(reference, dtype=np.float64)
    if f.shape != r.shape:
        raise ValueError(f"rms_error: field shape {f.shape} differs from reference shape {r.shape}")
    f0 = _as_ice(f)
    r0 = _as_ice(r)
    cover = (f0 != 0.0) | (r0 != 0.0)
    if water is not None:
        cover &= np.broadcast_to(np.asarray(water, bool), cover.shape)
    if not cover.any():
        return 0.0
    diff = (f0 - r0)[cover]
    return float(np.sqrt(np.mean(diff * diff)))


def rms_error_defined(field: np.ndarray, reference: np.ndarray) -> float:
    """sqrt(mean((f - r)^2)) over the cells where both f and r are finite.

    For a field that only exists where there is ice (siu, siv and sithick, the floe
    thickness, which the products write as NaN below the ice-present concentration of
    forecast.writers.sph_interpolation): read as 0 there, a cell whose concentration is
    just above that threshold in one run and just below it in the other would count the
    whole floe thickness as error, though the two runs differ there by a ten-thousandth
    of concentration (docs/bench/pareto.md, "The thickness measure"). Where the ice is
    is the business of the concentration's RMS error and of the IIEE.
    field, reference: arrays of the same shape. Returns 0 when no cell is defined in both.
    Raises ValueError on a shape mismatch.
    """
    f = np.asarray(field, dtype=np.float64)
    r = np.asarray(reference, dtype=np.float64)
    if f.shape != r.shape:
        raise ValueError(f"rms_error_defined: field shape {f.shape} differs from reference shape {r.shape}")
    both = np.isfinite(f) & np.isfinite(r)
    if not both.any():
        return 0.0
    diff = (f - r)[both]
    return float(np.sqrt(np.mean(diff * diff)))


def cell_areas(lat: np.ndarray, lon: np.ndarray) -> np.ndarray:
    """km2 of each cell of a regular grid with 1-D centre coordinates (lat, lon), degrees:
    A = R^2 d_lambda (sin phi_north - sin phi_south), cell edges half-way between centres."""
    lat = np.asarray(lat, dtype=np.float64)
    lon = np.asarray(lon, dtype=np.float64)
    if lat.ndim != 1 or lon.ndim != 1 or lat.size < 2 or lon.size < 2:
        raise ValueError("cell_areas needs 1-D lat and lon with at least 2 points each")
    dlat = abs(float(lat[1] - lat[0]))
    dlon = abs(float(lon[1] - lon[0]))
    north = np.radians(np.clip(lat + dlat / 2, -90.0, 90.0))
    south = np.radians(np.clip(lat - dlat / 2, -90.0, 90.0))
    band = EARTH_RADIUS_KM ** 2 * np.radians(dlon) * np.abs(np.sin(north) - np.sin(south))
    return np.repeat(band[:, None], lon.size, axis=1)


@dataclass(frozen=True)
class IceEdgeError:
    """IIEE split into its parts, km2 (Goessling et al. 2016)."""

    total: float        # O + U
    overestimate: float  # O: ice in the forecast, none in the reference
    underestimate: float  # U: ice in the reference, none in the forecast


def iiee(concentration: np.ndarray, reference: np.ndarray, areas: np.ndarray,
         threshold: float = ICE_EDGE_CONCENTRATION) -> IceEdgeError:
    """Integrated ice-edge error of ``concentration`` against ``reference`` (2-D, same
    shape as ``areas`` in km2): the area where one exceeds ``threshold`` and the other
    does not. NaN counts as open water."""
    f = _as_ice(concentration)
    r = _as_ice(reference)
    a = np.asarray(areas, dtype=np.float64)
    if not (f.shape == r.shape == a.shape):
        raise ValueError(f"iiee: shapes differ: forecast {f.shape}, reference {r.shape}, areas {a.shape}")
    ice_f = f > threshold
    ice_r = r > threshold
    over = float(np.sum(a[ice_f & ~ice_r]))
    under = float(np.sum(a[ice_r & ~ice_f]))
    return IceEdgeError(over + under, over, under)


def great_circle_km(lon1, lat1, lon2, lat2) -> np.ndarray:
    """Haversine distance, km, between points given in degrees (arrays broadcast)."""
    p1 = np.radians(np.asarray(lat1, dtype=np.float64))
    p2 = np.radians(np.asarray(lat2, dtype=np.float64))
    dp = p2 - p1
    dl = np.radians(np.asarray(lon2, dtype=np.float64) - np.asarray(lon1, dtype=np.float64))
    s = np.sin(dp / 2) ** 2 + np.cos(p1) * np.cos(p2) * np.sin(dl / 2) ** 2
    return 2.0 * EARTH_RADIUS_KM * np.arcsin(np.sqrt(np.clip(s, 0.0, 1.0)))


def endpoint_error_km(lon, lat, lon_ref, lat_ref) -> float:
    """Mean great-circle distance (km) between matched end points; particles with a
    non-finite position in either run (retired, melted) are left out. NaN if none match."""
    lon = np.asarray(lon, float)
    lat = np.asarray(lat, float)
    lon_ref = np.asarray(lon_ref, float)
    lat_ref = np.asarray(lat_ref, float)
    if lon.shape != lon_ref.shape or lat.shape != lat_ref.shape:
        raise ValueError(f"endpoint_error_km: {lon.shape} positions against {lon_ref.shape} reference positions")
    ok = np.isfinite(lon) & np.isfinite(lat) & np.isfinite(lon_ref) & np.isfinite(lat_ref)
    if not ok.any():
        return float("nan")
    return float(np.mean(great_circle_km(lon[ok], lat[ok], lon_ref[ok], lat_ref[ok])))


def series_rms(series, reference) -> float:
    """RMS difference of two time series of equal length (NaN read as 0: no ice at the site)."""
    a = _as_ice(series)
    b = _as_ice(reference)
    if a.shape != b.shape:
        raise ValueError(f"series_rms: series shape {a.shape} differs from reference {b.shape}")
    if a.size == 0:
        return 0.0
    return float(np.sqrt(np.mean((a - b) ** 2)))


def relative_to(value: float, scale: float) -> float:
    """value / scale, with 0 / 0 = 0 and x / 0 = inf, for error-to-reference ratios."""
    if scale == 0.0:
        return 0.0 if value == 0.0 else float("inf")
    return float(value / scale)


@dataclass
class EdgeError:
    """IIEE and its decomposition, km2."""

    iiee_km2: float
    overestimate_km2: float
    underestimate_km2: float
    absolute_extent_error_km2: float
    misplacement_error_km2: float


def _valid(*arrays):
    mask = np.ones(np.shape(arrays[0]), bool)
    for a in arrays:
        mask &= np.isfinite(a)
    return mask


def integrated_ice_edge_error(forecast, truth, cell_area_m2, threshold: float = ICE_EDGE_CONCENTRATION) -> EdgeError:
    """IIEE of two concentration fields on one grid, cell areas in m2 (broadcast); cells
    where either field is NaN (land, missing) are skipped."""
    forecast, truth = np.asarray(forecast, float), np.asarray(truth, float)
    area = np.broadcast_to(np.asarray(cell_area_m2, float), forecast.shape)
    ok = _valid(forecast, truth)
    over = float(np.sum(area[ok & (forecast > threshold) & (truth <= threshold)])) / 1e6
    under = float(np.sum(area[ok & (forecast <= threshold) & (truth > threshold)])) / 1e6
    total = over + under
    absolute = abs(over - under)
    return EdgeError(total, over, under, absolute, total - absolute)


def spatial_probability_score(members, truth, cell_area_m2, threshold: float = ICE_EDGE_CONCENTRATION) -> float:
    """SPS (km2) of an ensemble (members stacked on axis 0) against the observed field."""
    members = np.asarray(members, float)
    truth = np.asarray(truth, float)
    probability = np.mean(members > threshold, axis=0)
    observed = (truth > threshold).astype(float)
    area = np.broadcast_to(np.asarray(cell_area_m2, float), truth.shape)
    ok = _valid(truth, *members)
    return float(np.sum(area[ok] * (probability[ok] - observed[ok]) ** 2)) / 1e6


def drift_error_km_per_day(forecast_lon, forecast_lat, observed_lon, observed_lat, lead_hours: float) -> float:
    """Mean position error over the lead time, km/day."""
    if not lead_hours > 0:
        raise ValueError(f"lead_hours must be > 0, got {lead_hours}")
    distance = great_circle_km(forecast_lon, forecast_lat, observed_lon, observed_lat)
    return float(np.nanmean(distance)) / (lead_hours / 24.0)
