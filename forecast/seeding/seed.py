"""seed_particles: the lattice, the mass quadrature, edge-ice folding and the particle state (see the package docstring)."""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from forecast.coast import is_land
from forecast.errors import InputError, SceneError
from forecast.projection import LocalProjection
from solver.boundaries_raster import LandRaster
from solver.state import ParticleState

from .gridcheck import CONCENTRATION, THICKNESS, _check_inputs, _coastal_gaps, _fill_nearest, _grid_integral
from .lattice import _lattice, _spacing_m, _subsamples
from .report import SeedingReport
from .sampler import _GridSampler, _grid_step_m

FOLD_RADIUS_SPACINGS = 1.5       # edge ice is folded into a particle at most this far away
MAX_SUBSAMPLES = 8               # per axis


def seed_particles(lon2d, lat2d, concentration, thickness, bbox, spacing_m: float | None, min_concentration: float,
                   land: LandRaster, projection: LocalProjection, ice_density: float = 900.0,
                   default_thickness_m: float | None = None, u_east=None, v_north=None, source: str = "ice file",
                   spacing_deg: float | None = None, subsamples: int | None = None,
                   warnings: list[str] | None = None) -> tuple[ParticleState, SeedingReport]:
    """Seed SPH particles from an ice grid.

    lon2d, lat2d: grid node coordinates (degrees, 2-D); concentration (1) and
    thickness (m, floe thickness; None when the file has none) on those nodes;
    u_east, v_north: optional initial ice velocity (m/s) on the nodes.
    bbox: [lon_min, lat_min, lon_max, lat_max]; spacing_m (m) or spacing_deg (degrees);
    min_concentration (1); ice_density rho_i (kg/m3, default 900);
    default_thickness_m: used only where no thickness is given; source names the file
    in error messages. subsamples: quadrature points per cell axis (default: enough to
    resolve the land raster and half the ice grid spacing, 2 to 8). warnings: earlier
    warnings to carry in the report, ahead of the seeding's own.
    Raises InputError/SceneError for a box that is all land, no ice above the
    threshold, or NaN inside the ice area.
    """
    lon2d, lat2d, concentration, thickness = _check_inputs(lon2d, lat2d, concentration, thickness, source,
                                                         default_thickness_m)
    lon_min, lat_min, lon_max, lat_max = (float(v) for v in bbox)
    if spacing_deg is None and not (spacing_m and spacing_m > 0):
        raise SceneError("ice.spacing_m", f"must be positive, got {spacing_m}")
    centre_lon = 0.5 * (lon_min + lon_max)
    sampler = _GridSampler(lon2d, lat2d, projection, centre_lon)
    warnings = list(warnings or [])     # the caller's (what ingest noticed) come first
    coastal = _coastal_gaps(sampler.lon2d, lat2d, concentration, land, projection)
    if coastal.any():
        concentration, thickness, u_east, v_north = (
            None if a is None else _fill_nearest(np.ma.filled(np.ma.asarray(a, dtype=np.float64), np.nan), coastal)
            for a in (concentration, thickness, u_east, v_north))
        gx, gy = projection.forward(sampler.lon2d[coastal], lat2d[coastal])
        on_water = int((~is_land(land, gx, gy)).sum())
        if on_water:
            warnings.append(f"{on_water} grid cells on water next to the coast had no value and took the nearest "
                            "valid one (the product's land mask differs from the coastline)")

    lon, lat, x, y, inside = _lattice((lon_min, lat_min, lon_max, lat_max), projection, spacing_m, spacing_deg)
    candidate = inside & ~is_land(land, x, y)
    if not candidate.any():
        raise SceneError("domain.bbox", f"the box {list(bbox)} is all land at the particle spacing")

    uncovered = candidate & ~sampler.covers(lon, lat)
    if uncovered.any():
        # the ice product ends inside the box (a regional grid, or the edge of a polar one):
        # what lies beyond it cannot be told from open water, and is seeded as ice-free
        warnings.append(f"{100 * uncovered.sum() / candidate.sum():.1f} % of the box's water ({int(uncovered.sum())} "
                        f"of {int(candidate.sum())} lattice nodes) lies outside the ice grid of {source} "
                        f"(lon {np.nanmin(sampler.lon2d):.3f}..{np.nanmax(sampler.lon2d):.3f}, lat "
                        f"{np.nanmin(lat2d):.3f}..{np.nanmax(lat2d):.3f}) and is taken as ice-free")
    grid_volume = _grid_integral(lon2d, lat2d, sampler.lon2d, concentration, thickness, default_thickness_m,
                                 (lon_min, lat_min, lon_max, lat_max), min_concentration, land, projection, source)
    centre_c = sampler.sample(concentration, lon, lat)
    if np.all(np.isnan(centre_c[candidate])):
        raise InputError(source, f"the ice grid (lon {np.nanmin(sampler.lon2d):.3f}..{np.nanmax(sampler.lon2d):.3f}, "
                         f"lat {np.nanmin(lat2d):.3f}..{np.nanmax(lat2d):.3f}) has no valid value inside the box "
                         f"{list(bbox)}", variable=CONCENTRATION)
    seeded = candidate & (np.nan_to_num(centre_c, nan=-1.0) >= min_concentration)
    if not seeded.any():
        raise InputError(source, f"no ice with concentration >= {min_concentration} on water inside the box "
                         f"{list(bbox)} (largest found {np.nanmax(centre_c[candidate]):.3f})", variable=CONCENTRATION)

    spacing_x, spacing_y = _spacing_m(lon, lat, x, y, projection, spacing_m, spacing_deg)
    nominal = float(np.sqrt(spacing_x * spacing_y))
    grid_step = _grid_step_m(lon2d, lat2d, projection)
    if subsamples is None:
        target = max(land.dx, min(0.25 * grid_step, 0.5 * nominal))
        subsamples = int(np.clip(np.ceil(nominal / target), 2, MAX_SUBSAMPLES))

    # quadrature cells: the particles' and their lattice neighbours' (for edge ice),
    # including nodes on land or outside the box whose cells reach water in the box
    tree_all = cKDTree(np.column_stack([x, y]))
    near = np.zeros(x.shape, bool)
    near[seeded] = True
    for nbrs in tree_all.query_ball_point(np.column_stack([x[seeded], y[seeded]]), FOLD_RADIUS_SPACINGS * nominal):
        near[nbrs] = True
    cells = np.nonzero(near)[0]
    sub_lon, sub_lat, sub_x, sub_y, sub_area, _ = _subsamples(
        lon[cells], lat[cells], x[cells], y[cells], projection, spacing_m, spacing_deg, subsamples)
    c_sub = sampler.nearest(concentration, sub_lon, sub_lat)
    h_sub = sampler.nearest(thickness, sub_lon, sub_lat) if thickness is not None else np.full(c_sub.shape, np.nan)
    in_box = (sub_lon >= lon_min) & (sub_lon <= lon_max) & (sub_lat >= lat_min) & (sub_lat <= lat_max)
    ice = in_box & ~is_land(land, sub_x, sub_y) & (np.nan_to_num(c_sub, nan=-1.0) >= min_concentration)
    no_thickness = ice & ~np.isfinite(h_sub)
    if no_thickness.any():
        h_sub = np.where(no_thickness, default_thickness_m, h_sub)
    bad = ice & ~(h_sub > 0.0)
    if bad.any():
        k = np.argmax(bad.ravel())
        raise InputError(source, f"thickness must be positive where concentration >= {min_concentration}; "
                         f"found {h_sub.ravel()[k]} m at lon {sub_lon.ravel()[k]:.4f}, lat {sub_lat.ravel()[k]:.4f}",
                         variable=THICKNESS)
    volume_sub = np.where(ice, c_sub * h_sub * sub_area, 0.0)
    area_sub = np.where(ice, c_sub * sub_area, 0.0)
    quadrature_volume = float(volume_sub.sum())

    # fold the ice of cells that are not particles into the nearest particle
    is_particle = seeded[cells]
    particle_cells = np.nonzero(is_particle)[0]
    volume = volume_sub[particle_cells].sum(axis=1)
    area = area_sub[particle_cells].sum(axis=1)
    default_used = no_thickness[particle_cells].any(axis=1)
    edge_volume = volume_sub[~is_particle]
    folded = lost = 0.0
    if edge_volume.size and edge_volume.sum() > 0.0:
        tree = cKDTree(np.column_stack([x[cells][particle_cells], y[cells][particle_cells]]))
        edge_points = np.column_stack([sub_x[~is_particle].ravel(), sub_y[~is_particle].ravel()])
        has_ice = edge_volume.ravel() > 0.0
        dist, nearest = tree.query(edge_points[has_ice], distance_upper_bound=FOLD_RADIUS_SPACINGS * nominal)
        ok = np.isfinite(dist)
        np.add.at(volume, nearest[ok], edge_volume.ravel()[has_ice][ok])
        np.add.at(area, nearest[ok], area_sub[~is_particle].ravel()[has_ice][ok])
        np.logical_or.at(default_used, nearest[ok], no_thickness[~is_particle].ravel()[has_ice][ok])
        folded = float(edge_volume.ravel()[has_ice][ok].sum())
        lost = float(edge_volume.ravel()[has_ice][~ok].sum())
    keep = volume > 0.0
    if not keep.all():
        warnings.append(f"{int((~keep).sum())} lattice nodes above the threshold had no ice in their cell "
                        "(coast or box edge) and were dropped")
    p_index = cells[particle_cells][keep]
    if p_index.size == 0:
        raise InputError(source, f"no ice with concentration >= {min_concentration} on water inside the box "
                         f"{list(bbox)} at the particle spacing", variable=CONCENTRATION)
    volume, area, default_used = volume[keep], area[keep], default_used[keep]
    floe_thickness = volume / area

    u_x = v_y = None
    if u_east is not None or v_north is not None:
        u_x, v_y = _initial_velocity(sampler, u_east, v_north, lon[p_index], lat[p_index], projection, source)

    state = ParticleState.create(
        x=x[p_index], y=y[p_index], lat=lat[p_index], mass=ice_density * volume,
        floe_thickness=floe_thickness, smoothing_length=np.full(p_index.size, nominal), u=u_x, v=v_y)
    seeded_volume = float(volume.sum())
    difference = (seeded_volume - grid_volume) / grid_volume if grid_volume > 0 else float("inf")
    if abs(difference) > 0.01:
        warnings.append(f"seeded ice volume differs from the ice grid's cell sum by {100 * difference:.2f}% "
                        "(coast and threshold edges at the grid's resolution)")
    report = SeedingReport(
        source=source, n_particles=int(p_index.size), spacing_x_m=spacing_x, spacing_y_m=spacing_y,
        spacing_deg=spacing_deg, min_concentration=float(min_concentration), subsamples_per_axis=int(subsamples),
        seeded_volume_m3=seeded_volume, quadrature_volume_m3=quadrature_volume, grid_volume_m3=grid_volume,
        volume_relative_difference=float(difference), folded_volume_m3=folded, lost_volume_m3=lost,
        ice_area_m2=float(area.sum()), mean_floe_thickness_m=float(np.average(floe_thickness, weights=area)),
        default_thickness_m=default_thickness_m, default_thickness_particles=int(default_used.sum()),
        warnings=warnings)
    return state, report


def _initial_velocity(sampler, u_east, v_north, lon, lat, projection, source):
    """Initial ice velocity at the particles, rotated from east/north to projected x/y."""
    if u_east is None or v_north is None:
        raise InputError(source, "the ice velocity needs both eastward and northward components",
                         variable="eastward_sea_ice_velocity" if u_east is None else "northward_sea_ice_velocity")
    u = sampler.sample(np.ma.filled(np.ma.asarray(u_east, dtype=np.float64), np.nan), lon, lat)
    v = sampler.sample(np.ma.filled(np.ma.asarray(v_north, dtype=np.float64), np.nan), lon, lat)
    for name, values in (("eastward_sea_ice_velocity", u), ("northward_sea_ice_velocity", v)):
        if not np.isfinite(values).all():
            raise InputError(source, f"NaN inside the ice area: {int((~np.isfinite(values)).sum())} particles "
                             "without an initial velocity", variable=name)
    angle = projection.vector_rotation(lon, lat)
    cos_a, sin_a = np.cos(angle), np.sin(angle)
    return cos_a * u - sin_a * v, sin_a * u + cos_a * v
