"""SPH interpolation of particles onto a latitude-longitude grid and at points.

Grid (fields.nc). Each particle j spreads its mass over the water cells g of the
output grid with the SPH kernel, normalised so that nothing is lost:

    M_g = sum_j m_j W(x_g - x_j, l_j) / S_j,     S_j = sum_g W(x_g - x_j, l_j) a_g

where a_g is the cell's area (m2) and the sum for S_j runs over water cells. Then
sum_g M_g a_g = sum_j m_j exactly: ice volume sum_g hbar_g a_g equals the particles'
volume to rounding (the 1% requirement of the products). In the interior S_j is the
discrete integral of the kernel, 1 to about 1e-4 at the seed's 0.02 degree grid and
2 km smoothing length (Poisson summation: exp(-pi^2 l^2 / d^2)); the normalisation
matters at the coast and the grid's edge. A particle whose kernel reaches no water
cell centre (l much smaller than the grid) is given to the nearest water cell.

Other fields are mass-weighted, as in SPH (seed eq. 9 with m_j/M_j weights):
    h_g = sum_j m_j W_gj h_j / sum_j m_j W_gj    (floe thickness)
    U_g = sum_j m_j W_gj U_j / sum_j m_j W_gj    (velocity)
    hbar_g = M_g / rho_i,   A_g = min(1, hbar_g / h_g), and h_g = max(h_g, hbar_g)
(the ridging rule of PHYSICS.md section 1, so that A*h = hbar holds on the grid too).

Points (platform risk): plain SPH summation M(x) = sum_j m_j W(x - x_j, l_j).

Kernels (PHYSICS.md section 1): Gaussian W = exp(-(r/l)^2)/(pi l^2) truncated at 3l,
and Wendland C2 W = 7/(4 pi l^2) (1 - q/2)^4 (1 + 2q), q = r/l < 2 (solver.kernels).
"""
from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

from solver.kernels import KERNEL_CODES, kernel_code, kernel_value as _kernel

EARTH_RADIUS = 6371008.8  # m, mean radius (IUGG), for cell areas
KERNELS = KERNEL_CODES


@nb.njit(cache=True)
def _cell_range(centre: float, first: float, step: float, half_width: float, count: int):
    lo = int(np.floor((centre - half_width - first) / step))
    hi = int(np.ceil((centre + half_width - first) / step))
    return max(lo, 0), min(hi, count - 1)


@nb.njit(cache=True, parallel=True)
def _normalisation(p_lon, p_lat, p_x, p_y, p_l, active, node_x, node_y, lon0, lat0, dlon, dlat,
                   cell_area, water, kind):
    """S_j = sum over water cells of W(x_g - x_j, l_j) a_g, per particle (parallel over particles)."""
    n = p_x.shape[0]
    ny, nx = node_x.shape
    total = np.zeros(n)
    support = 3.0 if kind == 0 else 2.0
    for j in nb.prange(n):
        if not active[j]:
            continue
        reach = support * p_l[j]
        half_lat = reach / (EARTH_RADIUS * np.pi / 180.0)
        half_lon = half_lat / max(np.cos(np.deg2rad(p_lat[j])), 1e-3)
        i0, i1 = _cell_range(p_lon[j], lon0, dlon, half_lon, nx)
        k0, k1 = _cell_range(p_lat[j], lat0, dlat, half_lat, ny)
        s = 0.0
        for k in range(k0, k1 + 1):
            for i in range(i0, i1 + 1):
                if water[k, i]:
                    dx = node_x[k, i] - p_x[j]
                    dy = node_y[k, i] - p_y[j]
                    s += _kernel(dx * dx + dy * dy, p_l[j], kind) * cell_area[k]
        total[j] = s
    return total


@nb.njit(cache=True)
def _deposit(p_lon, p_lat, p_x, p_y, p_l, p_m, p_h, p_u, p_v, active, norm, node_x, node_y,
             lon0, lat0, dlon, dlat, cell_area, water, kind):
    """Scatter mass, mass*h, mass*u, mass*v onto the grid (serial: a scatter; cost N x stencil)."""
    ny, nx = node_x.shape
    mass = np.zeros((ny, nx))
    weight = np.zeros((ny, nx))
    weighted_h = np.zeros((ny, nx))
    weighted_u = np.zeros((ny, nx))
    weighted_v = np.zeros((ny, nx))
    support = 3.0 if kind == 0 else 2.0
    for j in range(p_x.shape[0]):
        if not active[j]:
            continue
        if norm[j] > 0.0:
            reach = support * p_l[j]
            half_lat = reach / (EARTH_RADIUS * np.pi / 180.0)
            half_lon = half_lat / max(np.cos(np.deg2rad(p_lat[j])), 1e-3)
            i0, i1 = _cell_range(p_lon[j], lon0, dlon, half_lon, nx)
            k0, k1 = _cell_range(p_lat[j], lat0, dlat, half_lat, ny)
            for k in range(k0, k1 + 1):
                for i in range(i0, i1 + 1):
                    if water[k, i]:
                        dx = node_x[k, i] - p_x[j]
                        dy = node_y[k, i] - p_y[j]
                        w = _kernel(dx * dx + dy * dy, p_l[j], kind)
                        if w > 0.0:
                            mw = p_m[j] * w
                            mass[k, i] += mw / norm[j]
                            weight[k, i] += mw
                            weighted_h[k, i] += mw * p_h[j]
                            weighted_u[k, i] += mw * p_u[j]
                            weighted_v[k, i] += mw * p_v[j]
        else:
            best = -1.0
            bk = -1
            bi = -1
            for k in range(ny):
                for i in range(nx):
                    if water[k, i]:
                        dx = node_x[k, i] - p_x[j]
                        dy = node_y[k, i] - p_y[j]
                        d2 = dx * dx + dy * dy
                        if best < 0.0 or d2 < best:
                            best = d2
                            bk = k
                            bi = i
            if bk >= 0:
                mass[bk, bi] += p_m[j] / cell_area[bk]
                weight[bk, bi] += p_m[j]
                weighted_h[bk, bi] += p_m[j] * p_h[j]
                weighted_u[bk, bi] += p_m[j] * p_u[j]
                weighted_v[bk, bi] += p_m[j] * p_v[j]
    return mass, weight, weighted_h, weighted_u, weighted_v


@nb.njit(cache=True, parallel=True)
def _sample_points(q_x, q_y, p_x, p_y, p_l, p_m, p_h, p_u, p_v, active, kind):
    """Plain SPH sums at query points: M, sum m W h, sum m W u, sum m W v (parallel over points)."""
    nq = q_x.shape[0]
    out = np.zeros((4, nq))
    for q in nb.prange(nq):
        for j in range(p_x.shape[0]):
            if active[j]:
                dx = q_x[q] - p_x[j]
                dy = q_y[q] - p_y[j]
                w = p_m[j] * _kernel(dx * dx + dy * dy, p_l[j], kind)
                out[0, q] += w
                out[1, q] += w * p_h[j]
                out[2, q] += w * p_u[j]
                out[3, q] += w * p_v[j]
    return out


# the same loops on one thread: starting a parallel region costs more than it saves for
# a few thousand particles (0.1-10 ms a call, the more so on a loaded machine; the
# solver's parallel_threshold, docs/bench/solver.md)
_normalisation_serial = nb.njit(cache=True)(_normalisation.py_func)
_sample_points_serial = nb.njit(cache=True)(_sample_points.py_func)
#: below this many active particles the serial kernels run
PARALLEL_MIN_PARTICLES = 4000


def _parallel(active) -> bool:
    return int(np.count_nonzero(active)) >= PARALLEL_MIN_PARTICLES


@dataclass
class OutputGrid:
    """The regular lat-lon grid of fields.nc: cell centres and cell areas, water mask."""

    lon: np.ndarray        # degrees east, cell centres (nx)
    lat: np.ndarray        # degrees north, cell centres (ny)
    node_x: np.ndarray     # m, (ny, nx) centres in the local projection
    node_y: np.ndarray     # m
    cell_area: np.ndarray  # m2, per row (ny): R^2 dlon (sin lat_n - sin lat_s)
    water: np.ndarray      # bool (ny, nx): cell centre is water

    @classmethod
    def for_bbox(cls, bbox, spacing_deg: float, projection, water_at=None) -> "OutputGrid":
        """Cells of ``spacing_deg`` covering ``bbox``; ``water_at(lon2d, lat2d) -> bool`` masks land."""
        lon_min, lat_min, lon_max, lat_max = bbox
        nx = max(1, int(round((lon_max - lon_min) / spacing_deg)))
        ny = max(1, int(round((lat_max - lat_min) / spacing_deg)))
        dlon = (lon_max - lon_min) / nx
        dlat = (lat_max - lat_min) / ny
        lon = lon_min + dlon * (np.arange(nx) + 0.5)
        lat = lat_min + dlat * (np.arange(ny) + 0.5)
        lon2d, lat2d = np.meshgrid(lon, lat)
        node_x, node_y = projection.forward(lon2d, lat2d)
        south = np.deg2rad(lat - 0.5 * dlat)
        north = np.deg2rad(lat + 0.5 * dlat)
        cell_area = EARTH_RADIUS ** 2 * np.deg2rad(dlon) * (np.sin(north) - np.sin(south))
        water = np.ones((ny, nx), bool) if water_at is None else np.asarray(water_at(lon2d, lat2d), bool)
        return cls(lon, lat, np.ascontiguousarray(node_x), np.ascontiguousarray(node_y), cell_area, water)

    @property
    def dlon(self) -> float:
        return float(self.lon[1] - self.lon[0]) if self.lon.size > 1 else 1.0

    @property
    def dlat(self) -> float:
        return float(self.lat[1] - self.lat[0]) if self.lat.size > 1 else 1.0


@dataclass
class GriddedIce:
    """Ice fields on the output grid (ny, nx); NaN where a field is undefined (no ice)."""

    concentration: np.ndarray   # 1
    floe_thickness: np.ndarray  # m (NaN without ice)
    mean_thickness: np.ndarray  # m, hbar = A h
    u_east: np.ndarray          # m/s (NaN without ice)
    v_north: np.ndarray         # m/s (NaN without ice)
    volume_error: float         # 1, relative difference of grid and particle ice volume


#: below this concentration a cell counts as ice-free for thickness and velocity, 1
ICE_PRESENT = 1e-3


def grid_particles(grid: OutputGrid, lon, lat, x, y, smoothing_length, mass, floe_thickness,
                   u_east, v_north, active, ice_density: float, kernel: str = "gaussian") -> GriddedIce:
    """Interpolate particles onto ``grid`` conserving mass (see the module docstring).

    Velocities must already be eastward/northward. ``ice_density`` in kg/m3.
    """
    kind = kernel_code(kernel)
    active = np.ascontiguousarray(active, dtype=np.bool_)
    args = [np.ascontiguousarray(a, dtype=np.float64) for a in (lon, lat, x, y, smoothing_length)]
    lon0, lat0 = float(grid.lon[0]), float(grid.lat[0])
    norm = (_normalisation if _parallel(active) else _normalisation_serial)(*args, active, grid.node_x, grid.node_y, lon0, lat0, grid.dlon, grid.dlat,
                          grid.cell_area, grid.water, kind)
    fields = [np.ascontiguousarray(a, dtype=np.float64) for a in (mass, floe_thickness, u_east, v_north)]
    mass_density, weight, weighted_h, weighted_u, weighted_v = _deposit(
        *args, *fields, active, norm, grid.node_x, grid.node_y, lon0, lat0, grid.dlon, grid.dlat,
        grid.cell_area, grid.water, kind)
    mean_thickness = mass_density / ice_density
    concentration, floe, u, v = _ice_fields(mean_thickness, weight, weighted_h, weighted_u, weighted_v)
    particle_volume = float(np.sum(np.asarray(mass, float)[active])) / ice_density
    grid_volume = float(np.sum(mean_thickness * grid.cell_area[:, None]))
    error = abs(grid_volume - particle_volume) / particle_volume if particle_volume > 0 else 0.0
    return GriddedIce(concentration, floe, mean_thickness, u, v, error)


def _ice_fields(mean_thickness, weight, weighted_h, weighted_u, weighted_v):
    """Concentration, floe thickness and velocity from SPH sums weighted by ``weight``.

    Floe thickness is the weighted mean, at least the mean thickness (the ridging rule of
    PHYSICS.md section 1, so that A = min(1, hbar / h) <= 1); floe thickness and velocity
    are NaN where there is no ice (A below ICE_PRESENT).
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        floe = np.where(weight > 0, weighted_h / weight, np.nan)
        floe = np.fmax(floe, mean_thickness)
        concentration = np.where(weight > 0, np.minimum(1.0, mean_thickness / floe), 0.0)
        ice = concentration >= ICE_PRESENT
        u = np.where(ice, weighted_u / weight, np.nan)
        v = np.where(ice, weighted_v / weight, np.nan)
    return concentration, np.where(ice, floe, np.nan), u, v


def sample_particles(query_x, query_y, x, y, smoothing_length, mass, floe_thickness, u_east, v_north,
                     active, ice_density: float, kernel: str = "gaussian") -> dict[str, np.ndarray]:
    """SPH values at query points (projected metres): concentration, floe_thickness (NaN without
    ice), mean_thickness, u_east, v_north (NaN without ice)."""
    kind = kernel_code(kernel)
    active = np.ascontiguousarray(active, dtype=np.bool_)
    kernel_sums = _sample_points if _parallel(active) else _sample_points_serial
    sums = kernel_sums(np.ascontiguousarray(query_x, float), np.ascontiguousarray(query_y, float),
                       *[np.ascontiguousarray(a, dtype=np.float64) for a in
                         (x, y, smoothing_length, mass, floe_thickness, u_east, v_north)], active, kind)
    mass_density, weighted_h, weighted_u, weighted_v = sums
    mean_thickness = mass_density / ice_density
    concentration, floe, u, v = _ice_fields(mean_thickness, mass_density, weighted_h, weighted_u, weighted_v)
    return {"concentration": concentration, "floe_thickness": floe,
            "mean_thickness": mean_thickness, "u_east": u, "v_north": v}
