"""Missing column forcing, parameterised from air temperature, cloud cover and the sun.

Formulae (each named in the list ``fill_missing`` returns, so the run can record it):
- specific humidity: a fixed relative humidity RH (0.9) over ice below 0 degC and over
  water above, q = RH q_s(T_a) (Parkinson and Washington 1979, JGR 84:311, who take
  RH = 90%); q_s from Buck (1981), see ``surface.saturation_specific_humidity``;
- clear-sky shortwave: Zillman (1972, Meteorological Study 26, Bureau of Meteorology):
  Q_0 = S_0 cos^2 Z / ((cos Z + 2.7) e_a 1e-5 + 1.085 cos Z + 0.10), e_a vapour pressure
  in Pa, S_0 = 1361 W/m2 (Kopp and Lean 2011); 0 when the sun is below the horizon;
- cloud correction of shortwave: Laevastu (1960, Soc. Sci. Fennica Comment. Phys.-Math.
  25:1), Q_sw = Q_0 (1 - 0.6 C^3);
- downward longwave: Koenig-Langlo and Augstein (1994, Meteorol. Z. 3:343), polar
  all-sky emissivity eps_a = 0.765 + 0.22 C^3, Q_lw = eps_a sigma (T_a + 273.15)^4;
- cloud fraction, when itself absent but needed: a constant ``default_cloud_fraction``
  (0.5, stated in the list, no climatology is assumed).
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from solver.errors import StateError
from solver.forcing import ThermoForcing

from .params import KELVIN, STEFAN_BOLTZMANN
from .sun import cos_solar_zenith

SOLAR_CONSTANT = 1361.0  # W/m2, total solar irradiance (Kopp and Lean 2011, GRL 38:L01706)


def saturation_vapour_pressure(temperature_c: np.ndarray) -> np.ndarray:
    """e_s (Pa) over ice below 0 degC and over water above (Buck 1981)."""
    t = np.asarray(temperature_c, dtype=np.float64)
    over_ice = 611.15 * np.exp(22.452 * t / (272.55 + t))
    over_water = 611.21 * np.exp(17.502 * t / (240.97 + t))
    return np.where(t < 0.0, over_ice, over_water)


def humidity_from_dew_point(dew_point_c, pressure=101325.0) -> np.ndarray:
    """q (kg/kg) from the 2-m dew point (degC): q = 0.622 e / (p - 0.378 e) with e the
    saturation vapour pressure over water at the dew point (Buck 1981), as the WMO
    defines the dew point (over water also below 0 degC)."""
    t = np.asarray(dew_point_c, dtype=np.float64)
    vapour = 611.21 * np.exp(17.502 * t / (240.97 + t))
    return 0.622 * vapour / (pressure - 0.378 * vapour)


def humidity_from_relative(air_temperature_c, relative_humidity=0.9, pressure=101325.0) -> np.ndarray:
    """q = 0.622 e / (p - 0.378 e) with e = RH e_s(T_a) (kg/kg)."""
    vapour = relative_humidity * saturation_vapour_pressure(air_temperature_c)
    return 0.622 * vapour / (pressure - 0.378 * vapour)


def vapour_pressure(specific_humidity, pressure=101325.0) -> np.ndarray:
    """e = q p / (0.622 + 0.378 q) (Pa)."""
    q = np.asarray(specific_humidity, dtype=np.float64)
    return q * pressure / (0.622 + 0.378 * q)


def zillman_clear_sky_shortwave(cos_zenith, vapour_pressure_pa) -> np.ndarray:
    """Clear-sky downward shortwave (W/m2), Zillman (1972); 0 at night."""
    mu = np.maximum(np.asarray(cos_zenith, dtype=np.float64), 0.0)
    denominator = (mu + 2.7) * vapour_pressure_pa * 1e-5 + 1.085 * mu + 0.10
    return SOLAR_CONSTANT * mu * mu / denominator


def laevastu_cloud_factor(cloud_fraction) -> np.ndarray:
    """Shortwave cloud transmission 1 - 0.6 C^3 (Laevastu 1960)."""
    return 1.0 - 0.6 * np.asarray(cloud_fraction, dtype=np.float64) ** 3


def koenig_langlo_longwave(air_temperature_c, cloud_fraction) -> np.ndarray:
    """Downward longwave (W/m2), Koenig-Langlo and Augstein (1994)."""
    emissivity = 0.765 + 0.22 * np.asarray(cloud_fraction, dtype=np.float64) ** 3
    return emissivity * STEFAN_BOLTZMANN * (np.asarray(air_temperature_c, dtype=np.float64) + KELVIN) ** 4


def _field(values, name: str, n: int, low: float | None = None, high: float | None = None) -> np.ndarray:
    """values broadcast to (n,); finite values outside [low, high] raise StateError.
    Non-finite values pass through (retired particles may carry them); the column step
    refuses them at alive particles, naming the field."""
    try:
        if type(values) is np.ndarray and values.dtype == np.float64 and values.shape == (n,):
            array = values.copy()    # what broadcast_to(...).copy() gives, without its machinery
        else:
            array = np.broadcast_to(np.asarray(values, dtype=np.float64), (n,)).copy()
    except ValueError as exc:
        raise StateError(f"{name} has shape {np.shape(values)}, expected ({n},) or a scalar") from exc
    finite = array[np.isfinite(array)]
    if low is not None and high is not None and ((finite < low) | (finite > high)).any():
        raise StateError(f"{name} must lie in [{low}, {high}]; "
                         f"got values from {finite.min()} to {finite.max()}")
    return array


def fill_missing(forcing: ThermoForcing, lat_deg, lon_deg, time_utc: np.datetime64,
                 relative_humidity: float = 0.9, default_cloud_fraction: float = 0.5,
                 pressure: float = 101325.0) -> tuple[ThermoForcing, list[str]]:
    """Return a complete copy of ``forcing`` and the list of what was parameterised.

    lat_deg, lon_deg: particle positions (degrees); time_utc: the instant (numpy.datetime64,
    UTC). Given fields are kept unchanged. Raises StateError naming an array of the wrong
    shape or with values out of range; NaN inputs give NaN outputs at the same points.
    """
    air = np.asarray(forcing.air_temperature, dtype=np.float64)
    n = air.shape[0] if air.ndim else 1
    air = _field(air, "ThermoForcing.air_temperature", n, -90.0, 60.0)
    lat = _field(lat_deg, "latitude", n, -90.0, 90.0)
    lon = _field(lon_deg, "longitude", n, -360.0, 360.0)
    filled: list[str] = []
    cloud = forcing.cloud_fraction
    needs_cloud = forcing.shortwave_down is None or forcing.longwave_down is None
    if cloud is None and needs_cloud:
        if not 0.0 <= default_cloud_fraction <= 1.0:
            raise StateError(f"default_cloud_fraction must lie in [0, 1], got {default_cloud_fraction}")
        cloud = np.full(n, float(default_cloud_fraction))
        filled.append(f"cloud_fraction: not given; constant {default_cloud_fraction:g} assumed")
    elif cloud is not None:
        cloud = _field(cloud, "ThermoForcing.cloud_fraction", n, 0.0, 1.0)
    humidity = forcing.specific_humidity
    if humidity is None:
        humidity = humidity_from_relative(air, relative_humidity, pressure)
        filled.append(f"specific_humidity: {relative_humidity:.0%} relative humidity at the air "
                      "temperature (Parkinson and Washington 1979; saturation after Buck 1981)")
    else:
        humidity = _field(humidity, "ThermoForcing.specific_humidity", n, 0.0, 0.1)
    shortwave = forcing.shortwave_down
    if shortwave is None:
        mu = cos_solar_zenith(lat, lon, time_utc)
        clear = zillman_clear_sky_shortwave(mu, vapour_pressure(humidity, pressure))
        shortwave = clear * laevastu_cloud_factor(cloud)
        filled.append("shortwave_down: clear sky after Zillman (1972) with the sun's position "
                      "(Spencer 1971), cloud factor 1 - 0.6 C^3 (Laevastu 1960)")
    longwave = forcing.longwave_down
    if longwave is None:
        longwave = koenig_langlo_longwave(air, cloud)
        filled.append("longwave_down: eps_a sigma T_a^4 with eps_a = 0.765 + 0.22 C^3 "
                      "(Koenig-Langlo and Augstein 1994)")
    completed = replace(forcing, specific_humidity=np.asarray(humidity, dtype=np.float64),
                        shortwave_down=np.asarray(shortwave, dtype=np.float64),
                        longwave_down=np.asarray(longwave, dtype=np.float64),
                        cloud_fraction=None if cloud is None else np.asarray(cloud, dtype=np.float64))
    return completed, filled
