"""Make the sample scenes' input files (docs/samples.md says where every number comes from).

    python samples/make_samples.py [liaodong_1999 | bohai_storm | all] [--out DIR]

``liaodong_1999`` is the seed case (Ji and Yue 2001; shared PHYSICS.md section 6):
1999-02-08 06:00 to 02-12 06:00 UTC in Liaodong Bay. Published facts used:

- a rafted thick-ice patch between (121.75E, 40.69N) and (121.89E, 40.55N), mean
  thickness 35 cm, area about 100 km2, surrounded by thin ice under 10 cm (seed sec. 3);
- a 0.02 x 0.02 degree initial grid, the patch as 7 x 7 = 49 particles (seed sec. 3);
- Liaodong Bay tides: regular semidiurnal, M2-dominated, near-rectilinear along the bay
  axis (NE-SW), M2 peak 0.36-0.70 m/s in the eastern bay;
- February winds mostly N-NW, 4-6 m/s mean; air -5 to -8 C with milder spells; the
  ice drifted S/SW, most of it south of JZ20-2 by 02-11 17:00, and partly melted.

The paper's wind/temperature series (its figure 3) and its tidal model are not in the
text: the values here are built from the facts above and are labelled synthetic in the
files' global attributes. ``bohai_storm`` is a synthetic Bohai-wide cold-surge scene
for scaling (>= 50,000 particles at 1 km). Nothing here is random.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import shapely

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import layouts  # noqa: E402  (the sibling module, found through the line above)

from forecast.coast import land_geometry  # noqa: E402

SOLAR_CONSTANT = 1361.0       # W/m2 (Kopp and Lean 2011)
STEFAN_BOLTZMANN = 5.670e-8   # W/m2/K4
HOUR = np.timedelta64(3600, "s")
SYNTHETIC = ("synthetic sample built by samples/make_samples.py from published facts "
             "(docs/samples.md); not observations")


# ----------------------------------------------------------------------- helpers
def water_at(lon2d, lat2d, bbox) -> np.ndarray:
    """True where the full-resolution GSHHS coastline puts a point in the sea."""
    land = land_geometry(bbox, "gshhg", margin_deg=0.5)
    shapely.prepare(land)
    return ~shapely.contains_xy(land, lon2d, lat2d)


def piecewise(t_hours, knots) -> np.ndarray:
    """Linear interpolation through (hour, value) knots."""
    hours, values = zip(*knots)
    return np.interp(t_hours, hours, values)


def cos_zenith(times, lat2d, lon2d) -> np.ndarray:
    """Cosine of the solar zenith angle, clipped at 0 (Spencer 1971 declination and
    equation of time). times: datetime64 (nt,) -> (nt, ny, nx)."""
    t = times.astype("datetime64[s]")
    day = (t - t.astype("datetime64[Y]")).astype("timedelta64[s]").astype(np.float64) / 86400.0
    gamma = 2.0 * np.pi * day / 365.0
    declination = (0.006918 - 0.399912 * np.cos(gamma) + 0.070257 * np.sin(gamma) - 0.006758 * np.cos(2 * gamma)
                   + 0.000907 * np.sin(2 * gamma) - 0.002697 * np.cos(3 * gamma) + 0.00148 * np.sin(3 * gamma))
    eq_time_min = 229.18 * (0.000075 + 0.001868 * np.cos(gamma) - 0.032077 * np.sin(gamma)
                            - 0.014615 * np.cos(2 * gamma) - 0.040849 * np.sin(2 * gamma))
    utc_hours = (day % 1.0) * 24.0
    solar_time = utc_hours[:, None, None] + lon2d[None] / 15.0 + eq_time_min[:, None, None] / 60.0
    hour_angle = np.radians(15.0 * (solar_time - 12.0))
    lat_r = np.radians(lat2d)[None]
    dec = declination[:, None, None]
    mu = np.sin(lat_r) * np.sin(dec) + np.cos(lat_r) * np.cos(dec) * np.cos(hour_angle)
    return np.clip(mu, 0.0, None)


def hourly_accumulation(times, flux_fn) -> np.ndarray:
    """ERA5 accumulation at each valid time: the flux (W/m2) integrated over the
    preceding hour, J/m2 (6 sub-steps, midpoint rule)."""
    total = 0.0
    for k in range(6):
        total = total + flux_fn(times - HOUR + (2 * k + 1) * HOUR // 12) * 600.0
    return total


def shortwave_down(times, lat2d, lon2d, cloud_fn) -> np.ndarray:
    """Q_sw = S0 mu (0.72 (1 - 0.62 tcc)): a clear-sky transmissivity of 0.72 and the
    cloud factor of Reed (1977, 0.62), W/m2."""
    return SOLAR_CONSTANT * cos_zenith(times, lat2d, lon2d) * 0.72 * (1.0 - 0.62 * cloud_fn(times))


def longwave_down(t2m_kelvin, tcc) -> np.ndarray:
    """Q_lw = eps_a sigma T^4 with eps_a = 0.7 + 0.2 tcc (clear sky about 0.7 in cold
    dry air, towards 0.9 under cloud), W/m2."""
    return (0.7 + 0.2 * tcc) * STEFAN_BOLTZMANN * t2m_kelvin**4


def wind_components(speed, direction_from_deg):
    """(u, v) of a wind blowing FROM direction_from_deg (meteorological convention)."""
    rad = np.radians(direction_from_deg)
    return -speed * np.sin(rad), -speed * np.cos(rad)


def rectilinear_tide(amplitude, axis_from_north_deg, phase_deg, minor_ratio: float):
    """Harmonic constants of a near-rectilinear tidal current: major axis amplitude A
    along azimuth theta (degrees from north, 0-180), minor axis ``minor_ratio * A``.

    u = A sin(theta) cos(wt - g) - b cos(theta) sin(wt - g), v = A cos(theta) cos(wt - g)
    + b sin(theta) sin(wt - g) (b = minor_ratio A, counter-clockwise), written as
    amplitude and Greenwich phase lag per component.
    """
    theta = np.radians(axis_from_north_deg)
    g = np.radians(phase_deg)
    b = minor_ratio * amplitude
    # a cos(wt - g) + c sin(wt - g) = R cos(wt - g - atan2(c, a))
    ua, uc = amplitude * np.sin(theta), -b * np.cos(theta)
    va, vc = amplitude * np.cos(theta), b * np.sin(theta)
    u_amp, v_amp = np.hypot(ua, uc), np.hypot(va, vc)
    u_phase = np.degrees(g + np.arctan2(uc, ua)) % 360.0
    v_phase = np.degrees(g + np.arctan2(vc, va)) % 360.0
    return u_amp, u_phase, v_amp, v_phase


# ------------------------------------------------------------------ seed case
SEED_START = np.datetime64("1999-02-08T06:00:00", "s")
SEED_BBOX = (120.9, 39.9, 122.5, 41.0)
PATCH = (121.75, 40.55, 121.89, 40.69)            # lon_min, lat_min, lon_max, lat_max (seed)
PATCH_RING_CONCENTRATION = (0.95, 0.95, 0.95, 0.95)  # centre cell, then rings 1-3 (rafted: near-compact)
PATCH_RING_THICKNESS_M = (0.40, 0.38, 0.35, 0.33)    # rafted ice, simple mean 0.346 m (seed: 35 cm)
THIN_ICE = (0.10, 0.06)                              # concentration, thickness m (seed: thin ice < 10 cm)


def seed_ice(out: Path) -> dict:
    """ice.nc: a 0.02-degree grid whose cells in the patch are the seed's 7 x 7 cells."""
    lon = np.round(np.arange(120.60, 122.80 + 1e-9, 0.02), 2)
    lat = np.round(np.arange(39.60, 41.20 + 1e-9, 0.02), 2)
    lon2d, lat2d = np.meshgrid(lon, lat)
    water = water_at(lon2d, lat2d, (lon[0], lat[0], lon[-1], lat[-1]))
    concentration = np.where(water, THIN_ICE[0], np.nan)
    thickness = np.where(water, THIN_ICE[1], np.nan)
    in_patch = (lon2d > PATCH[0]) & (lon2d < PATCH[2]) & (lat2d > PATCH[1]) & (lat2d < PATCH[3])
    centre_i = np.round((lon2d - 121.82) / 0.02).astype(int)
    centre_j = np.round((lat2d - 40.62) / 0.02).astype(int)
    ring = np.maximum(np.abs(centre_i), np.abs(centre_j))
    for r in range(4):
        concentration[in_patch & (ring == r)] = PATCH_RING_CONCENTRATION[r]
        thickness[in_patch & (ring == r)] = PATCH_RING_THICKNESS_M[r]
    layouts.write_cmems_ice(out / "ice.nc", SEED_START, lat, lon, concentration, thickness, {
        "title": "Liaodong Bay initial sea ice, 1999-02-08 06:00 UTC (seed case)",
        "source": SYNTHETIC,
        "comment": ("Thick rafted patch between 121.75E 40.69N and 121.89E 40.55N as 7 x 7 cells of 0.02 degrees "
                    "(Ji and Yue 2001, from NOAA AVHRR and icebreaker data): rafted, so near-compact, concentration "
                    "0.95 (synthetic), ice-covered area 175 km2 (the seed's about 100 km2 cannot be met by 49 "
                    "compact cells of 0.02 degrees, 184 km2); floe thickness 0.40 to 0.33 m, mean 0.35 m. "
                    "Surrounding thin ice: 0.06 m at concentration 0.10, below the scene threshold, so only the "
                    "patch is modelled, as in the seed. Land cells from GSHHS full resolution are NaN."),
        "references": "Ji S., Yue Q. (2001) Numerical simulation of local drifting sea ice in Liaodong Bay by SPH",
    })
    return {"patch_cells": int(in_patch.sum()), "water_cells": int(water.sum())}


def seed_weather(t_hours):
    """Synthetic JZ20-2 weather as functions of hours since 1999-02-08 06:00 UTC.

    0-30 h: N 6 m/s, -7 C; 30-60 h: a milder spell, NNW 3.5 m/s, daytime air just above
    0 C; 60-96 h: a weak cold surge, N 6.5-7 m/s, back to -8 C. Mean speed 5.6 m/s
    (seed: N-NW, 4-6 m/s). Ice drifts to the right of a northerly: south-south-west,
    as the seed reports.
    """
    speed = piecewise(t_hours, [(-12, 5.5), (0, 6.0), (28, 6.0), (36, 3.5), (56, 3.5), (64, 6.5), (90, 7.0), (110, 6.0)])
    # degrees the wind blows from, unwrapped through north (360 = N, 365 = N by E)
    direction = piecewise(t_hours, [(-12, 350), (0, 355), (28, 360), (36, 340), (56, 340), (64, 360), (110, 365)])
    base_c = piecewise(t_hours, [(-12, -8.0), (0, -7.5), (30, -6.0), (48, -0.5), (60, -2.0), (72, -5.0),
                                 (96, -8.0), (110, -8.0)])
    cloud = piecewise(t_hours, [(-12, 0.2), (28, 0.2), (36, 0.6), (58, 0.6), (66, 0.3), (110, 0.3)])
    dew_depression = piecewise(t_hours, [(-12, 4.0), (30, 4.0), (40, 2.0), (58, 2.0), (66, 4.0), (110, 4.0)])
    return speed, direction, base_c, cloud, dew_depression


def _hours_since(times, start):
    return (times.astype("datetime64[s]") - start).astype(np.float64) / 3600.0


def seed_atmosphere(out: Path) -> dict:
    """atmosphere.nc in the ERA5 new-CDS layout, 0.25 degrees, hourly 02-08 00Z to 02-12 12Z."""
    times = np.arange(np.datetime64("1999-02-08T00:00:00"), np.datetime64("1999-02-12T12:00:01"), HOUR)
    lat = np.arange(41.5, 39.5 - 1e-9, -0.25)
    lon = np.arange(120.5, 123.0 + 1e-9, 0.25)
    lon2d, lat2d = np.meshgrid(lon, lat)
    t_h = _hours_since(times, SEED_START)
    speed, direction, base_c, cloud, dew_depression = seed_weather(t_h)
    local_hour = ((t_h + 6.0 + 8.0) % 24.0)   # UTC+8 local time
    diurnal = 1.5 * np.cos(2 * np.pi * (local_hour - 14.0) / 24.0)   # warmest at 14:00 local
    # weak spatial structure: 0.5 K colder per degree north, wind 5 % stronger per degree east
    air_c = (base_c + diurnal)[:, None, None] - 0.5 * (lat2d - 40.5)[None]
    u, v = wind_components(speed[:, None, None] * (1.0 + 0.05 * (lon2d - 121.75))[None], direction[:, None, None])
    tcc = np.broadcast_to(cloud[:, None, None], air_c.shape)

    def cloud_fn(tt):
        return seed_weather(_hours_since(tt, SEED_START))[3][:, None, None]

    def air_kelvin(tt):
        th = _hours_since(tt, SEED_START)
        lh = (th + 14.0) % 24.0
        return (seed_weather(th)[2] + 1.5 * np.cos(2 * np.pi * (lh - 14.0) / 24.0))[:, None, None] \
            - 0.5 * (lat2d - 40.5)[None] + 273.15

    ssrd = hourly_accumulation(times, lambda tt: shortwave_down(tt, lat2d, lon2d, cloud_fn))
    strd = hourly_accumulation(times, lambda tt: longwave_down(air_kelvin(tt), cloud_fn(tt)) * np.ones_like(lat2d))
    fields = {"u10": u, "v10": v, "t2m": air_c + 273.15, "d2m": air_c - dew_depression[:, None, None] + 273.15,
              "tcc": tcc, "ssrd": ssrd, "strd": strd}
    layouts.write_era5_cds(out / "atmosphere.nc", times, lat, lon, fields, {
        "title": "Liaodong Bay 10-m wind, 2-m air temperature and radiation, 1999-02-08 to 02-12 (seed case)",
        "source": SYNTHETIC,
        "comment": ("Wind and air temperature stand in for the JZ20-2 platform record (seed figure 3, not in the "
                    "text): N 6 m/s, a milder NNW 3.5 m/s spell with daytime air just above 0 C, then a weak "
                    "N cold surge 6.5-7 m/s and -8 C; diurnal range 3 K. Radiation: clear-sky solar geometry, "
                    "transmissivity 0.72, cloud factor 0.62 (Reed 1977); longwave eps = 0.7 + 0.2 tcc. "
                    "Accumulated over the hour ending at valid_time, J m**-2."),
    })
    mean_speed = float(np.mean(speed[(t_h >= 0) & (t_h <= 96)]))
    return {"mean_wind_speed_m_s": round(mean_speed, 2), "air_c_range": [round(float(air_c.min()), 1),
                                                                         round(float(air_c.max()), 1)]}


def seed_tides(out: Path) -> dict:
    """tides.nc: M2, S2, K1, O1 currents, M2 along the bay axis (30 degrees from north)."""
    lon = np.round(np.arange(120.50, 122.90 + 1e-9, 0.05), 2)
    lat = np.round(np.arange(39.50, 41.30 + 1e-9, 0.05), 2)
    lon2d, lat2d = np.meshgrid(lon, lat)
    water = water_at(lon2d, lat2d, (lon[0], lat[0], lon[-1], lat[-1]))
    east = np.clip((lon2d - 121.0) / 1.0, 0.0, 1.0)
    m2_amplitude = 0.36 + 0.34 * east          # 0.36 m/s west of 121E to 0.70 m/s at 122E (seed)
    m2_phase = 95.0 + 25.0 * (lat2d - 40.5)    # the tidal wave runs up the bay: later in the north
    constituents = {
        # name: (amplitude factor on M2, phase offset from M2 in degrees, minor/major ratio)
        "m2": (1.00, 0.0, 0.10), "s2": (0.28, 35.0, 0.10), "k1": (0.12, 105.0, 0.20), "o1": (0.09, 65.0, 0.20)}
    arrays = {k: [] for k in ("ua", "up", "va", "vp")}
    for factor, offset, minor in constituents.values():
        ua, up, va, vp = rectilinear_tide(factor * m2_amplitude, 30.0, m2_phase + offset, minor)
        for key, values in zip(("ua", "up", "va", "vp"), (ua, up, va, vp)):
            arrays[key].append(np.where(water, values, np.nan))
    layouts.write_tides(out / "tides.nc", list(constituents), lat, lon, np.stack(arrays["ua"]), np.stack(arrays["up"]),
                        np.stack(arrays["va"]), np.stack(arrays["vp"]), {
        "title": "Liaodong Bay tidal-current harmonic constants (seed case)",
        "source": SYNTHETIC,
        "comment": ("Regular semidiurnal, M2-dominated, near-rectilinear currents along the bay axis (30 degrees "
                    "east of north, NE-SW), M2 0.36 m/s west of 121E rising to 0.70 m/s in the eastern bay "
                    "(seed); S2/K1/O1 at 0.28/0.12/0.09 of M2, typical Bohai ratios; minor/major 0.1 "
                    "(semidiurnal) and 0.2 (diurnal); phases from a wave progressing up the bay."),
    })
    return {"m2_peak_range_m_s": [0.36, 0.70]}


SEED_SCENE = """\
# The seed case: Ji and Yue (2001), Liaodong Bay, 1999-02-08 06:00 UTC, 96 h.
# Made by samples/make_samples.py; docs/samples.md gives the origin of every number.
name = "liaodong-1999"
start = 1999-02-08T06:00:00Z
duration_hours = 96

[domain]
bbox = [120.9, 39.9, 122.5, 41.0]
land = "gshhg"

[ice]
file = "ice.nc"
spacing_deg = 0.02          # the seed's 0.02 x 0.02 degree grid: the patch is 7 x 7 = 49 particles
min_concentration = 0.15    # the surrounding thin ice (concentration 0.10) gets no particles

[forcing]
atmosphere = "atmosphere.nc"
tides = "tides.nc"

[physics]
rheology = "viscous-plastic"
thermodynamics = true
tilt = "from-currents"
ice_strength = 1.0e4
strength_concentration_exponent = 20.0
ellipse_ratio = 2.0
ocean_heat_flux = 30.0      # W/m2, an assumption for the tidally mixed shallow bay (docs/samples.md)

[numerics]
# Chosen from the 96-h run time against error sweep (docs/bench/pareto.md, 2026-12-14):
# 1.06 % from the converged reference (dt 10 s) at 2.8 % of its cost, on the Pareto front;
# the seed's own 60 s step with the product's forcing-change and error bounds: 0.40 % at 5.8 %.
dt_dynamics = 300.0             # base of the adaptive step (k x 300 s); the seed ran 60 s
dt_thermodynamics = 600.0
dt_forcing_change = 0.16        # the forcing may change by 16 % of itself over a step
mevp_error_tolerance = 1.0e-4   # m/s, the mEVP error rule's bound (the default is 5e-5)

[output]
interval_hours = 1
grid_spacing_deg = 0.02

# Platform positions are approximate, placed from the seed's description: JZ9-3 in the
# thick-ice work area near its northern edge, JZ20-2 south of the patch.
[[platforms]]
name = "JZ9-3"
lon = 121.82
lat = 40.67
structure = "vertical"
width_m = 1.5
design_thickness_m = 0.5    # designed for 50 cm single-layer ice (seed)

[[platforms]]
name = "JZ20-2"
lon = 121.81
lat = 40.52
structure = "cone"
width_m = 4.0
"""


def liaodong_1999(out: Path) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    facts = {**seed_ice(out), **seed_atmosphere(out), **seed_tides(out)}
    (out / "scene.toml").write_text(SEED_SCENE)
    return facts


# ------------------------------------------------------------- Bohai cold surge
STORM_START = np.datetime64("2010-01-21T00:00:00", "s")
#: the atmosphere and ocean files end at + 102 h (exclusive bound of np.arange): a 96-h run fits
STORM_FORCING_END = np.datetime64("2010-01-25T06:00:01")
STORM_BBOX = (117.5, 37.0, 122.5, 41.0)


def storm_ice_edge_lat(lon):
    """Latitude of the ice edge (degrees north) along the Bohai, a severe winter after
    the 2009/10 season: the Liaodong Bay ice reaching the bay mouth, Bohai Bay iced."""
    return np.interp(lon, [117.5, 118.6, 119.2, 120.0, 120.8, 121.6, 122.5], [38.2, 38.3, 38.9, 39.1, 39.2, 39.6, 39.7])


def storm_ice(out: Path) -> dict:
    """ice.nc (CMEMS layout, 1/30 degree): ice north of the edge line and in a coastal band."""
    step = 1.0 / 30.0
    lon = np.arange(117.0 + step / 2, 123.0, step)
    lat = np.arange(36.5 + step / 2, 41.5, step)
    lon2d, lat2d = np.meshgrid(lon, lat)
    box = (lon[0], lat[0], lon[-1], lat[-1])
    water = water_at(lon2d, lat2d, box)
    from scipy import ndimage

    km_per_cell = 111.2 * step * np.cos(np.radians(39.0))
    coast_km = ndimage.distance_transform_edt(water) * km_per_cell   # distance from land, km (approx.)
    north_km = (lat2d - storm_ice_edge_lat(lon2d)) * 111.2           # beyond the edge line, km
    yellow_sea = (lon2d > 121.3) & (lat2d < 39.9) & (lat2d > 38.5) & (lon2d > 121.3 + (39.9 - lat2d) * 0.8)
    north_km = np.where(yellow_sea, -50.0, north_km)                 # the Yellow Sea side: coastal band only
    reach_km = np.maximum(north_km, 12.0 - coast_km)                 # coastal band 12 km wide everywhere
    concentration = np.clip(0.2 + reach_km / 40.0, 0.0, 0.95)
    concentration = np.where(reach_km > 0.0, concentration, 0.0)
    thickness = np.clip(0.08 + 0.25 * (lat2d - 38.0) / 3.0 + 0.10 * np.exp(-coast_km / 10.0), 0.05, 0.6)
    thickness = np.where(concentration > 0, thickness, 0.0)
    concentration = np.where(water, concentration, np.nan)
    thickness = np.where(water, thickness, np.nan)
    layouts.write_cmems_ice(out / "ice.nc", STORM_START, lat, lon, concentration, thickness, {
        "title": "Bohai initial sea ice, severe-winter cold surge (synthetic scaling scene)",
        "source": SYNTHETIC,
        "comment": ("Ice north of an edge line (38.2N in Bohai Bay, 39.1N off Qinhuangdao, 39.6N at the Liaodong "
                    "Bay mouth) and in a 12 km coastal band everywhere; concentration 0.2 at the edge rising "
                    "to 0.95 over 30 km; thickness 0.08-0.45 m, thicker to the north and at the coast."),
    })
    in_box = (lon2d >= STORM_BBOX[0]) & (lon2d <= STORM_BBOX[2]) & (lat2d >= STORM_BBOX[1]) & (lat2d <= STORM_BBOX[3])
    ice_km2 = float(np.sum((np.nan_to_num(concentration) >= 0.15) & in_box) * km_per_cell * 111.2 * step)
    return {"ice_area_above_threshold_km2": round(ice_km2)}


def storm_atmosphere(out: Path) -> dict:
    """atmosphere.nc in the ERA5 legacy (int16 packed) layout: a 72-h northerly cold surge, then
    light winds to 102 h (a 96-h forecast from the scene's start fits, with 6 h to spare each side)."""
    times = np.arange(np.datetime64("2010-01-20T18:00:00"), STORM_FORCING_END, HOUR)
    lat = np.arange(42.0, 36.0 - 1e-9, -0.25)
    lon = np.arange(116.5, 123.5 + 1e-9, 0.25)
    lon2d, lat2d = np.meshgrid(lon, lat)
    t_h = _hours_since(times, STORM_START)
    speed = piecewise(t_h, [(-6, 6.0), (6, 9.0), (18, 16.0), (36, 15.0), (54, 10.0), (72, 7.0), (84, 6.0)])
    direction = piecewise(t_h, [(-6, 320), (12, 350), (36, 365), (60, 350), (84, 330)])   # 365: 5, unwrapped
    # the surge is strongest over open water in the central Bohai and the strait
    enhance = 1.0 + 0.15 * np.exp(-(((lon2d - 120.0) / 1.5) ** 2 + ((lat2d - 38.8) / 1.0) ** 2))
    u, v = wind_components(speed[:, None, None] * enhance[None], direction[:, None, None])

    def air_c_at(tt):
        base = piecewise(_hours_since(tt, STORM_START), [(-6, -6.0), (12, -9.0), (30, -16.0), (48, -14.0),
                                                         (72, -9.0), (84, -8.0)])
        return base[:, None, None] - 0.8 * (lat2d - 39.0)[None]

    def cloud_fn(tt):
        return piecewise(_hours_since(tt, STORM_START), [(-6, 0.7), (18, 0.4), (30, 0.1), (84, 0.2)])[:, None, None]

    air_c = air_c_at(times)
    cloud = np.broadcast_to(cloud_fn(times), air_c.shape)
    ssrd = hourly_accumulation(times, lambda tt: shortwave_down(tt, lat2d, lon2d, cloud_fn))
    strd = hourly_accumulation(times, lambda tt: longwave_down(air_c_at(tt) + 273.15, cloud_fn(tt)))
    fields = {"u10": u, "v10": v, "t2m": air_c + 273.15, "d2m": air_c - 5.0 + 273.15, "tcc": cloud,
              "ssrd": ssrd, "strd": strd}
    layouts.write_era5_legacy(out / "atmosphere.nc", times, lat, lon, fields, {
        "title": "Bohai cold surge, 2010-01-21 00Z + 72 h, light winds to + 102 h (synthetic)",
        "source": SYNTHETIC,
        "history": "ERA5 legacy netCDF layout (int16 packed, hours since 1900)",
        "comment": ("Northerly cold surge: 6 m/s NW rising to 16 m/s N in 18 h, easing to 7 m/s by 72 h "
                    "(Bohai cold surges: 10-20 m/s); 15 % stronger over the central basin; air -6 to -16 C."),
    })
    return {"peak_wind_m_s": round(float(np.hypot(u, v).max()), 1)}


def storm_tides(out: Path) -> dict:
    """tides.nc: M2/S2/K1/O1 over the whole Bohai, axes following the basins."""
    lon = np.round(np.arange(117.0, 123.0 + 1e-9, 0.1), 2)
    lat = np.round(np.arange(36.5, 41.5 + 1e-9, 0.1), 2)
    lon2d, lat2d = np.meshgrid(lon, lat)
    water = water_at(lon2d, lat2d, (lon[0], lat[0], lon[-1], lat[-1]))
    w_liaodong = np.clip((lat2d - 39.3) / 0.4, 0, 1) * np.clip((lon2d - 119.8) / 0.4, 0, 1)
    w_strait = np.clip((lon2d - 120.3) / 0.4, 0, 1) * np.clip((39.3 - lat2d) / 0.4, 0, 1)
    w_bohai_bay = np.clip((118.9 - lon2d) / 0.4, 0, 1)
    w_central = np.clip(1.0 - w_liaodong - w_strait - w_bohai_bay, 0, 1)
    weights = np.stack([w_liaodong, w_strait, w_bohai_bay, w_central])
    weights /= weights.sum(axis=0)
    axis = np.tensordot([30.0, 100.0, 80.0, 60.0], weights, 1)     # degrees from north
    m2_amplitude = np.tensordot([0.60, 0.80, 0.45, 0.35], weights, 1)
    m2_phase = 60.0 + 30.0 * (lat2d - 38.0) + 10.0 * (lon2d - 120.0)
    constituents = {"m2": (1.00, 0.0, 0.10), "s2": (0.28, 35.0, 0.10), "k1": (0.15, 105.0, 0.25),
                    "o1": (0.12, 65.0, 0.25)}
    arrays = {k: [] for k in ("ua", "up", "va", "vp")}
    for factor, offset, minor in constituents.values():
        values = rectilinear_tide(factor * m2_amplitude, axis, m2_phase + offset, minor)
        for key, value in zip(("ua", "up", "va", "vp"), values):
            arrays[key].append(np.where(water, value, np.nan))
    layouts.write_tides(out / "tides.nc", list(constituents), lat, lon, np.stack(arrays["ua"]), np.stack(arrays["up"]),
                        np.stack(arrays["va"]), np.stack(arrays["vp"]), {
        "title": "Bohai tidal-current harmonic constants (synthetic)",
        "source": SYNTHETIC,
        "comment": ("M2 major axes along the basins (Liaodong Bay 30, strait 100, Bohai Bay 80, central 60 degrees "
                    "from north), M2 0.35-0.80 m/s, strongest in the Bohai Strait; S2/K1/O1 at 0.28/0.15/0.12 "
                    "of M2."),
    })
    return {"constituents": list(constituents)}


def storm_ocean(out: Path) -> dict:
    """ocean.nc (CMEMS currents layout): a weak wind-driven southward residual, 6-hourly."""
    times = np.arange(np.datetime64("2010-01-20T18:00:00"), STORM_FORCING_END, 6 * HOUR)
    step = 1.0 / 12.0
    lon = np.arange(117.0, 123.0 + 1e-9, step)
    lat = np.arange(36.5, 41.5 + 1e-9, step)
    lon2d, lat2d = np.meshgrid(lon, lat)
    water = water_at(lon2d, lat2d, (lon[0], lat[0], lon[-1], lat[-1]))
    ramp = np.clip(_hours_since(times, STORM_START) / 24.0, 0.0, 1.0)[:, None, None]
    u = np.where(water, -0.02 * ramp * np.ones_like(lon2d), np.nan)
    v = np.where(water, -0.06 * ramp * np.exp(-((lon2d - 120.5) / 1.5) ** 2), np.nan)
    layouts.write_cmems_currents(out / "ocean.nc", times, lat, lon, u, v, {
        "title": "Bohai surface residual current during the cold surge (synthetic)",
        "source": SYNTHETIC,
        "comment": "Wind-driven southward residual up to 0.06 m/s, ramped up over the first 24 h; no tides.",
    })
    return {}


STORM_SCENE = """\
# A Bohai-wide winter cold surge for scaling: >= 50,000 particles at 1 km over the real coastline.
# Synthetic forcing, made by samples/make_samples.py (docs/samples.md).
name = "bohai-storm"
start = 2010-01-21T00:00:00Z
duration_hours = 72

[domain]
bbox = [117.5, 37.0, 122.5, 41.0]
land = "gshhg"

[ice]
file = "ice.nc"
spacing_m = 1000
min_concentration = 0.15

[forcing]
atmosphere = "atmosphere.nc"
ocean = "ocean.nc"
tides = "tides.nc"

[physics]
rheology = "viscous-plastic"
thermodynamics = true

[numerics]
# chosen in docs/bench/bohai-pareto.md: fixed 180 s steps (the ice's 1 m/s storm and tidal drift
# holds the adaptive step at 60 s by its CFL bound), column steps every 900 s (a multiple of 180 s
# that keeps 0.1 h and 0.25 h runs whole); the mEVP error bound at 3e-4 m/s (docs/bench/bohai-bound.md:
# a fifth fewer iterations than 2e-4 in calm hours, a tenth in the storm's peak, the same products
# within 0.1 point; 5e-4 moved the peak's thickness at +8 h by 1.6 % and was not taken); the mEVP cap
# at 300 pseudo-iterations (docs/bench/bohai-cap.md: from +30 h nearly every solve ends at the cap above
# the bound; 300 against 500 takes 29 % fewer iterations at the peak and 23 % at +84 h, each product
# measure within 0.5 point of the 500 cap's against a tight run, and within 0.15 point over six hours from
# +30 h; 200 moved the end points by 0.9 point)
dt_dynamics = 180.0
dt_thermodynamics = 900.0
dt_max_factor = 1
mevp_error_tolerance = 3e-4
mevp_max_iterations = 300

[output]
interval_hours = 3
grid_spacing_deg = 0.05

[[platforms]]
name = "JZ20-2"
lon = 121.81
lat = 40.52
structure = "cone"
width_m = 4.0
"""


def bohai_storm(out: Path) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    facts = {**storm_ice(out), **storm_atmosphere(out), **storm_tides(out), **storm_ocean(out)}
    (out / "scene.toml").write_text(STORM_SCENE)
    return facts


SAMPLES = {"liaodong_1999": liaodong_1999, "bohai_storm": bohai_storm}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", default=["all"], help="liaodong_1999, bohai_storm or all")
    parser.add_argument("--out", type=Path, default=HERE, help="parent folder (default: samples/)")
    args = parser.parse_args(argv)
    names = list(SAMPLES) if args.names in (["all"], []) else args.names
    unknown = [n for n in names if n not in SAMPLES]
    if unknown:
        parser.error(f"unknown sample(s) {unknown}; known: {list(SAMPLES)}")
    for name in names:
        facts = SAMPLES[name](args.out / name)
        print(f"{name}: {args.out / name} {facts}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
