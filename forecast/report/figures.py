"""The report's figures (matplotlib, Agg canvas; no global pyplot state).

- map.png: the coastline (GSHHG polygons, or the scene's mask), the final concentration,
  the 0.15 ice edge at the start and the end, particle tracks, final drift vectors (at
  most MAX_DRAWN of each) and the platforms;
- timeseries.png: mean thickness, mean concentration, relative area and mean velocity
  (the four panels of the seed's Fig. 5).
"""
from __future__ import annotations

from pathlib import Path

import netCDF4
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure

LAND_COLOUR = "#d9cfb8"
MAX_DRAWN = 2000  # tracks and drift vectors drawn at most (every k-th particle beyond that)
PNG_METADATA = {"Software": None}  # no version string, so that runs compare byte for byte


def _polygons(geometry):
    if geometry is None or geometry.is_empty:
        return []
    return list(getattr(geometry, "geoms", [geometry]))


def _draw_polygons(ax, geometry, **style):
    for poly in _polygons(geometry):
        if poly.geom_type != "Polygon":
            continue
        x, y = poly.exterior.xy
        ax.fill(x, y, **style)


def _draw_edge(ax, feature, colour, label):
    geom = feature["geometry"]
    first = True
    for polygon in geom.get("coordinates", []):
        for ring in polygon:
            ring = np.asarray(ring)
            ax.plot(ring[:, 0], ring[:, 1], color=colour, lw=1.4, label=label if first else None)
            first = False


def draw_map(path: Path, fields_nc: Path, particles_nc: Path, ice_edge: dict, land_geometry, bbox,
             platforms, title: str) -> None:
    lon_min, lat_min, lon_max, lat_max = bbox
    fig = Figure(figsize=(8.0, 6.4), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    with netCDF4.Dataset(fields_nc) as nc:
        conc = np.ma.masked_less(np.ma.filled(nc["siconc"][-1].astype(float), 0.0), 0.01)
        mesh = ax.pcolormesh(nc["lon"][:], nc["lat"][:], conc, cmap="Blues", vmin=0.0, vmax=1.0, shading="nearest")
        fig.colorbar(mesh, ax=ax, label="sea-ice concentration at the end (1)", shrink=0.8)
    _draw_polygons(ax, land_geometry, color=LAND_COLOUR, ec="#7a6f58", lw=0.6, zorder=2)
    features = ice_edge.get("features", [])
    if features:
        _draw_edge(ax, features[0], "#2c7fb8", f"ice edge {features[0]['properties']['time']}")
        _draw_edge(ax, features[-1], "#d95f0e", f"ice edge {features[-1]['properties']['time']}")
    with netCDF4.Dataset(particles_nc) as nc:
        lon = np.ma.filled(nc["lon"][:].astype(float), np.nan)
        lat = np.ma.filled(nc["lat"][:].astype(float), np.nan)
        u = np.ma.filled(nc["u"][:, -1].astype(float), np.nan)
        v = np.ma.filled(nc["v"][:, -1].astype(float), np.nan)
    stride = max(1, lon.shape[0] // MAX_DRAWN)
    tracks = [np.column_stack([lon[k], lat[k]]) for k in range(0, lon.shape[0], stride)]
    ax.add_collection(LineCollection(tracks, colors="0.35", linewidths=0.5, alpha=0.6, zorder=3))
    ok = np.isfinite(lon[:, -1]) & np.isfinite(u)
    ok[np.arange(ok.size) % stride != 0] = False
    if np.any(ok):
        ax.quiver(lon[ok, -1], lat[ok, -1], u[ok], v[ok], color="#b30000", scale=15.0, width=0.0025, zorder=4,
                  label="drift at the end (m/s)")
    for platform in platforms:
        ax.plot(platform.lon, platform.lat, marker="^" if platform.structure == "cone" else "s", color="k",
                ms=7, zorder=5)
        ax.annotate(platform.name, (platform.lon, platform.lat), xytext=(5, 5), textcoords="offset points",
                    fontsize=9, zorder=5)
    ax.set_xlim(lon_min, lon_max)
    ax.set_ylim(lat_min, lat_max)
    ax.set_aspect(1.0 / np.cos(np.deg2rad(0.5 * (lat_min + lat_max))))
    ax.set_xlabel("longitude (degrees east)")
    ax.set_ylabel("latitude (degrees north)")
    ax.set_title(title, fontsize=10)
    if ax.get_legend_handles_labels()[0]:   # no ice edge and no ice left: nothing to name
        ax.legend(loc="lower right", fontsize=7)
    fig.savefig(path, format="png", metadata=PNG_METADATA)


def draw_timeseries(path: Path, series: dict, title: str) -> None:
    hours = _hours(series["time"])

    def values(name):
        return np.array([np.nan if v is None else v for v in series[name]], float)

    fig = Figure(figsize=(8.0, 7.0), dpi=110)
    FigureCanvasAgg(fig)
    panels = (("mean_thickness_m", "mean thickness (m)"), ("mean_concentration", "mean concentration (1)"),
              ("relative_area", "ice area / initial (1)"), ("mean_speed", "mean velocity (m/s)"))
    for i, (name, label) in enumerate(panels):
        ax = fig.add_subplot(4, 1, i + 1)
        ax.plot(hours, values(name), color="k", lw=1.2, label=label.split(" (")[0])
        if name == "relative_area":
            ax.plot(hours, values("relative_particle_area"), color="0.5", lw=1.0, ls="--",
                    label="particle footprint / initial")
            ax.legend(fontsize=7, loc="upper left")
        if name == "mean_speed":
            ax.plot(hours, values("mean_along_axis"), color="#2c7fb8", lw=1.0, label="along bay axis (NE +)")
            ax.axhline(0.0, color="0.6", lw=0.6)
            ax.legend(fontsize=7, loc="upper left")
        ax.set_ylabel(label, fontsize=8)
        ax.grid(alpha=0.3)
        if i < 3:
            ax.tick_params(labelbottom=False)
    ax.set_xlabel(f"hours since {series['time'][0] if series['time'] else ''}")
    fig.suptitle(title, fontsize=10)
    fig.savefig(path, format="png", metadata=PNG_METADATA)


def _hours(times: list[str]) -> np.ndarray:
    stamps = np.array([np.datetime64(t.rstrip("Z")) for t in times], dtype="datetime64[s]")
    if stamps.size == 0:
        return np.zeros(0)
    return (stamps - stamps[0]).astype(np.int64) / 3600.0


def draw_comparison(path: Path, runs: dict[str, dict], title: str) -> None:
    """Two runs side by side (e.g. viscous-plastic against free drift): relative area,
    mean concentration and the spread of the particle velocities (m/s) over time.
    ``runs`` maps a label to {"series": summary series, "spread": per-time spread}."""
    fig = Figure(figsize=(8.0, 6.0), dpi=110)
    FigureCanvasAgg(fig)
    panels = (("relative_area", "ice area / initial (1)"), ("mean_concentration", "mean concentration (1)"),
              ("spread", "velocity spread (m/s)"))
    for i, (name, label) in enumerate(panels):
        ax = fig.add_subplot(3, 1, i + 1)
        for run_label, run in runs.items():
            values = run["spread"] if name == "spread" else run["series"][name]
            hours = _hours(run["series"]["time"])
            ax.plot(hours, np.array([np.nan if v is None else v for v in values], float), lw=1.2, label=run_label)
        ax.set_ylabel(label, fontsize=8)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
        if i < 2:
            ax.tick_params(labelbottom=False)
    ax.set_xlabel("hours since the start")
    fig.suptitle(title, fontsize=10)
    fig.savefig(path, format="png", metadata=PNG_METADATA)
