"""The scene's local projection: metres about the scene centre (azimuthal equidistant)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from pyproj import Transformer

#: point sets at least this large are inverted through the interpolation table
#: (:class:`InverseTable`); smaller ones (the seed case's 49 particles) go to pyproj
#: directly and never pay for building one
TABLE_MIN_POINTS = 4096
TABLE_SPACING_M = 4000.0    # m between the table's nodes
TABLE_PAD_M = 100_000.0     # m around the expected extent or the first points' bounding box
#: the table is used only if it reproduces pyproj at its check points to this (m; it does
#: to about 1e-8 m over Bohai: tests/forecast/test_projection_table.py)
TABLE_CHECK_M = 1e-4
ROTATION_STEP_DEG = 1e-4    # degrees of longitude of the finite difference in vector_rotation
EARTH_RADIUS_M = 6_371_000.0


@dataclass
class LocalProjection:
    """Azimuthal-equidistant projection centred on (lon0, lat0), WGS84.

    Distances from the centre are exact; at Bohai scales (a few hundred km) the
    scale error elsewhere is below 0.2%.
    """

    lon0: float
    lat0: float
    _fwd: Transformer = field(init=False, repr=False)
    _inv: Transformer = field(init=False, repr=False)
    _table: object = field(init=False, repr=False, default=None, compare=False)
    _expected: tuple | None = field(init=False, repr=False, default=None, compare=False)

    def __post_init__(self):
        crs = f"+proj=aeqd +lat_0={self.lat0} +lon_0={self.lon0} +datum=WGS84 +units=m +no_defs"
        self._fwd = Transformer.from_crs("EPSG:4326", crs, always_xy=True)
        self._inv = Transformer.from_crs(crs, "EPSG:4326", always_xy=True)

    @property
    def proj4(self) -> str:
        return f"+proj=aeqd +lat_0={self.lat0} +lon_0={self.lon0} +datum=WGS84 +units=m +no_defs"

    @classmethod
    def for_bbox(cls, bbox) -> "LocalProjection":
        lon_min, lat_min, lon_max, lat_max = bbox
        return cls(0.5 * (lon_min + lon_max), 0.5 * (lat_min + lat_max))

    def forward(self, lon, lat):
        x, y = self._fwd.transform(np.asarray(lon, float), np.asarray(lat, float))
        return np.asarray(x), np.asarray(y)

    def inverse(self, x, y):
        lon, lat = self._inv.transform(np.asarray(x, float), np.asarray(y, float))
        return np.asarray(lon), np.asarray(lat)

    def box_extent(self, bbox, samples: int = 65) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) m of the lon/lat box [lon_min, lat_min, lon_max,
        lat_max], its four edges sampled at ``samples`` points each (the box's edges are
        curves in this projection)."""
        x, y = self.forward(*box_ring(bbox, samples))
        return float(x.min()), float(y.min()), float(x.max()), float(y.max())

    def vector_rotation(self, lon, lat):
        """Angle (radians) from geographic east to projected x at each point, so that
        (u_x, v_y) = R(angle) (u_east, v_north). Found by finite differences of the projection:
        the direction of the chord to the point ROTATION_STEP_DEG further east."""
        lon = np.asarray(lon, float)
        lat = np.asarray(lat, float)
        x0, y0 = self.forward(lon, lat)
        x1, y1 = self.forward(lon + ROTATION_STEP_DEG, lat)
        return np.arctan2(y1 - y0, x1 - x0)

    def geographic(self, x, y, rotation: bool = False):
        """lon, lat (degrees) of projected points (x, y), and with ``rotation`` the
        :meth:`vector_rotation` angle there (lon, lat, angle).

        Large point sets (TABLE_MIN_POINTS or more) are inverted by :class:`InverseTable`,
        a table of pyproj's inverse interpolated by piecewise bicubic polynomials, within
        TABLE_CHECK_M of pyproj (tests/forecast/test_projection_table.py: about 1e-7 m
        in position and 1e-10 rad in angle); its angle is :meth:`vector_rotation`'s
        finite difference, the direction of the chord to the point ROTATION_STEP_DEG
        further east, that point found by Newton steps on the table. Smaller sets, points
        outside the table and projections the table cannot follow go to pyproj
        (:meth:`inverse`, :meth:`vector_rotation`)."""
        table = None
        if np.size(x) >= TABLE_MIN_POINTS and np.ndim(x) == 1:
            x = np.ascontiguousarray(x, dtype=np.float64)
            y = np.ascontiguousarray(y, dtype=np.float64)
            table = self._table_for(x, y)
        if table is None:
            lon, lat = self.inverse(x, y)
            return (lon, lat, self.vector_rotation(lon, lat)) if rotation else (lon, lat)
        lon = np.empty(x.shape)
        lat = np.empty(x.shape)
        angle = np.empty(x.shape) if rotation else np.empty(0)
        outside = np.empty(x.shape, np.bool_)
        missed = _table_inverse(table.nodes_lon, table.nodes_lat, table.x0, table.y0, table.spacing,
                                self.lon0, x, y, lon, lat, angle, rotation, ROTATION_STEP_DEG, outside)
        if missed:
            lon_o, lat_o = self.inverse(x[outside], y[outside])
            lon[outside], lat[outside] = lon_o, lat_o
            if rotation:
                angle[outside] = self.vector_rotation(lon_o, lat_o)
        return (lon, lat, angle) if rotation else (lon, lat)

    def expect_extent(self, extent) -> None:
        """Points of :meth:`geographic` are expected within ``extent`` (x_min, y_min,
        x_max, y_max) m (the particles' open boundary): a table built later covers that
        extent, whatever the points it is first built for, so a run resumed from a
        checkpoint interpolates on the same table as the run it continues. Costs nothing
        until a table is built."""
        self._expected = tuple(float(v) for v in extent)

    def _table_for(self, x, y):
        """The interpolation table, built on first use over the expected extent, or
        around these points when none is expected (None when the projection cannot be
        tabulated here)."""
        table = self._table
        if table is None:
            if self._expected is not None and all(math.isfinite(v) for v in self._expected):
                extent = self._expected
            else:
                finite = np.isfinite(x) & np.isfinite(y)
                if not finite.any():
                    return None
                extent = (float(x[finite].min()), float(y[finite].min()), float(x[finite].max()),
                          float(y[finite].max()))
            table = InverseTable.build(self, extent)
            self._table = table if table is not None else False
        return table or None


@dataclass
class InverseTable:
    """pyproj's inverse at the nodes of a regular grid in (x, y): longitude east of lon0
    and latitude, degrees, each (ny, nx), nodes at x0 + i spacing, y0 + j spacing."""

    nodes_lon: np.ndarray
    nodes_lat: np.ndarray
    x0: float
    y0: float
    spacing: float

    @classmethod
    def build(cls, projection: LocalProjection, extent, spacing: float = TABLE_SPACING_M,
              pad: float = TABLE_PAD_M) -> "InverseTable | None":
        """The table over ``extent`` (x_min, y_min, x_max, y_max) m widened by ``pad``;
        None where it would reach within 5 degrees of a pole or half the Earth's
        circumference from the centre, or where it misses pyproj by more than
        TABLE_CHECK_M at the centres of its cells (checked on a sample of them)."""
        x_min, y_min, x_max, y_max = extent
        reach = max(abs(x_min), abs(x_max), abs(y_min), abs(y_max)) + pad
        if not math.isfinite(reach) or reach > 0.25 * math.pi * EARTH_RADIUS_M:
            return None
        x0 = spacing * (math.floor((x_min - pad) / spacing) - 1)
        y0 = spacing * (math.floor((y_min - pad) / spacing) - 1)
        nx = int(math.ceil((x_max + pad - x0) / spacing)) + 2
        ny = int(math.ceil((y_max + pad - y0) / spacing)) + 2
        xs = x0 + spacing * np.arange(nx)
        ys = y0 + spacing * np.arange(ny)
        gx, gy = np.meshgrid(xs, ys)
        lon, lat = projection.inverse(gx.ravel(), gy.ravel())
        if not (np.all(np.isfinite(lon)) and np.all(np.isfinite(lat)) and np.max(np.abs(lat)) < 85.0):
            return None
        east = _east_of(np.asarray(lon, float), projection.lon0).reshape(ny, nx)
        table = cls(np.ascontiguousarray(east), np.ascontiguousarray(np.asarray(lat, float).reshape(ny, nx)),
                    float(x0), float(y0), float(spacing))
        return table if table.misses(projection) <= TABLE_CHECK_M else None

    def misses(self, projection: LocalProjection, count: int = 509) -> float:
        """Largest distance (m, on a sphere of EARTH_RADIUS_M) between the table's and
        pyproj's inverse at ``count`` cell centres spread over the table."""
        ny, nx = self.nodes_lat.shape
        k = np.arange(count)
        # cell centres of the interpolated cells (index 1 .. n - 3), spread by a stride
        # prime to the grid so that rows, columns and edges are all visited
        i = 1 + (k * 7919) % max(nx - 3, 1)
        j = 1 + (k * 104729) % max(ny - 3, 1)
        x = self.x0 + self.spacing * (i + 0.5)
        y = self.y0 + self.spacing * (j + 0.5)
        lon_t = np.empty(count)
        lat_t = np.empty(count)
        outside = np.empty(count, np.bool_)
        _table_inverse(self.nodes_lon, self.nodes_lat, self.x0, self.y0, self.spacing, projection.lon0,
                       x, y, lon_t, lat_t, np.empty(0), False, ROTATION_STEP_DEG, outside)
        lon_p, lat_p = projection.inverse(x, y)
        d_lat = np.deg2rad(lat_t - lat_p)
        d_lon = np.deg2rad(_east_of(lon_t, lon_p)) * np.cos(np.deg2rad(lat_p))
        return float(EARTH_RADIUS_M * np.max(np.hypot(d_lat, d_lon)))


def _east_of(lon, lon0):
    """lon - lon0 wrapped into [-180, 180) degrees."""
    return (np.asarray(lon, float) - lon0 + 180.0) % 360.0 - 180.0


@njit(cache=True, inline="always")
def _cubic_weights(t):
    """Lagrange weights of the nodes -1, 0, 1, 2 at t in [0, 1], and their derivatives in t."""
    a = t + 1.0
    b = t - 1.0
    c = t - 2.0
    w0 = -t * b * c / 6.0
    w1 = a * b * c / 2.0
    w2 = -a * t * c / 2.0
    w3 = a * t * b / 6.0
    d0 = -(3.0 * t * t - 6.0 * t + 2.0) / 6.0
    d1 = (3.0 * t * t - 4.0 * t - 1.0) / 2.0
    d2 = -(3.0 * t * t - 2.0 * t - 2.0) / 2.0
    d3 = (3.0 * t * t - 1.0) / 6.0
    return w0, w1, w2, w3, d0, d1, d2, d3


@njit(cache=True, inline="always")
def _table_point(nodes_lon, nodes_lat, x0, y0, spacing, xk, yk):
    """(inside, east, north, d east/dx, d east/dy, d north/dx, d north/dy) at (xk, yk):
    tensor-product cubic Lagrange interpolation of the table on the 4 x 4 nodes around
    the point, derivatives per metre; inside is False (and the rest 0) outside the
    table's interpolated cells or at a non-finite point."""
    ny, nx = nodes_lat.shape
    fx = (xk - x0) / spacing
    fy = (yk - y0) / spacing
    if not (fx >= 1.0 and fx < nx - 2.0 and fy >= 1.0 and fy < ny - 2.0):
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    i = int(fx)
    j = int(fy)
    ax0, ax1, ax2, ax3, dx0, dx1, dx2, dx3 = _cubic_weights(fx - i)
    ay0, ay1, ay2, ay3, dy0, dy1, dy2, dy3 = _cubic_weights(fy - j)
    east = 0.0
    north = 0.0
    e_x = 0.0
    e_y = 0.0
    n_x = 0.0
    n_y = 0.0
    for q in range(4):
        wy = ay0 if q == 0 else (ay1 if q == 1 else (ay2 if q == 2 else ay3))
        vy = dy0 if q == 0 else (dy1 if q == 1 else (dy2 if q == 2 else dy3))
        row = j - 1 + q
        la, lb, lc, ld = nodes_lon[row, i - 1], nodes_lon[row, i], nodes_lon[row, i + 1], nodes_lon[row, i + 2]
        pa, pb, pc, pd = nodes_lat[row, i - 1], nodes_lat[row, i], nodes_lat[row, i + 1], nodes_lat[row, i + 2]
        e = ax0 * la + ax1 * lb + ax2 * lc + ax3 * ld
        n = ax0 * pa + ax1 * pb + ax2 * pc + ax3 * pd
        east += wy * e
        north += wy * n
        e_x += wy * (dx0 * la + dx1 * lb + dx2 * lc + dx3 * ld)
        n_x += wy * (dx0 * pa + dx1 * pb + dx2 * pc + dx3 * pd)
        e_y += vy * e
        n_y += vy * n
    return True, east, north, e_x / spacing, e_y / spacing, n_x / spacing, n_y / spacing


NEWTON_STEPS = 2   # Newton steps for the finite difference's second point (each gains ~1e5 in accuracy)


@njit(cache=True)
def _table_inverse(nodes_lon, nodes_lat, x0, y0, spacing, lon0, x, y, lon, lat, angle, rotation, step_deg,
                   outside):
    """lon, lat at the points from the table (``_table_point``); with ``rotation`` also
    the angle atan2(y_1 - y, x_1 - x) of the chord to the point (x_1, y_1) whose table
    longitude is ``step_deg`` further east at the same latitude, found from the linear
    guess by NEWTON_STEPS Newton steps on the table. outside[k] set (and nothing
    written) where a point, or its chord's end, lies outside the table's interpolated
    cells or is not finite. Returns the number outside."""
    missed = 0
    for k in range(x.shape[0]):
        inside, east, north, e_x, e_y, n_x, n_y = _table_point(nodes_lon, nodes_lat, x0, y0, spacing, x[k], y[k])
        if inside and rotation:
            # (dx, dy) with table(x + dx, y + dy) = (east + step, north)
            det = e_x * n_y - e_y * n_x
            dx = n_y * step_deg / det
            dy = -n_x * step_deg / det
            for _ in range(NEWTON_STEPS):
                inside, e1, n1, a, b, c, d = _table_point(nodes_lon, nodes_lat, x0, y0, spacing, x[k] + dx,
                                                          y[k] + dy)
                if not inside:
                    break
                re = (east + step_deg) - e1
                rn = north - n1
                det = a * d - b * c
                dx += (d * re - b * rn) / det
                dy += (a * rn - c * re) / det
            if inside:
                angle[k] = math.atan2(dy, dx)
        if not inside:
            outside[k] = True
            missed += 1
            continue
        outside[k] = False
        value = lon0 + east
        if value >= 180.0:
            value -= 360.0
        elif value < -180.0:
            value += 360.0
        lon[k] = value
        lat[k] = north
    return missed


def box_ring(bbox, samples: int) -> tuple[np.ndarray, np.ndarray]:
    """(lon, lat) of the lon/lat box [lon_min, lat_min, lon_max, lat_max] as a closed ring
    walked anticlockwise, each of its four edges sampled at ``samples`` points."""
    lon_min, lat_min, lon_max, lat_max = bbox
    t = np.linspace(0.0, 1.0, samples)
    lon = np.concatenate([lon_min + (lon_max - lon_min) * t, np.full(samples, lon_max),
                          lon_max - (lon_max - lon_min) * t, np.full(samples, lon_min)])
    lat = np.concatenate([np.full(samples, lat_min), lat_min + (lat_max - lat_min) * t,
                          np.full(samples, lat_max), lat_max - (lat_max - lat_min) * t])
    return lon, lat
