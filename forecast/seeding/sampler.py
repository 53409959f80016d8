"""Sampling of the ice grid's fields at points: bilinear on regular lon/lat axes, nearest node otherwise."""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from forecast.projection import LocalProjection


class _GridSampler:
    """NaN-aware bilinear sampling of fields given on (lon2d, lat2d) nodes.

    A separable grid (lon varies along columns only, lat along rows only, either
    direction, any spacing) is sampled by index arithmetic; a curvilinear grid by
    linear interpolation on a Delaunay triangulation of its valid nodes in the local
    projection. Invalid neighbours drop out and the weights are renormalised, so a
    point next to land-masked cells takes the valid sea values; a point with no valid
    neighbour, or outside the grid, gives NaN.
    """

    def __init__(self, lon2d, lat2d, projection: LocalProjection, centre_lon: float):
        self.lon2d = (lon2d - centre_lon + 180.0) % 360.0 - 180.0 + centre_lon
        self.lat2d = lat2d
        self.projection = projection
        lon1d, lat1d = self.lon2d[0, :], lat2d[:, 0]
        self.separable = (np.allclose(self.lon2d, lon1d[None, :], atol=1e-9, rtol=0)
                          and np.allclose(lat2d, lat1d[:, None], atol=1e-9, rtol=0)
                          and _monotonic(lon1d) and _monotonic(lat1d))
        if self.separable:
            self.lon_flip = lon1d.size > 1 and lon1d[0] > lon1d[-1]
            self.lat_flip = lat1d.size > 1 and lat1d[0] > lat1d[-1]
            self.lon1d = lon1d[::-1] if self.lon_flip else lon1d
            self.lat1d = lat1d[::-1] if self.lat_flip else lat1d
        else:
            self.node_xy = np.column_stack(projection.forward(self.lon2d.ravel(), lat2d.ravel()))

    def _orient(self, values):
        if self.lat_flip:
            values = values[::-1, :]
        if self.lon_flip:
            values = values[:, ::-1]
        return values

    def _nearest_node(self, lon, lat):
        """(whether within 1.5 grid steps, index) of each point's nearest node of a
        curvilinear grid, flattened (the k-d tree is built on first use)."""
        if not hasattr(self, "_tree"):
            self._tree = cKDTree(self.node_xy)
            self._max_step = 1.5 * _grid_step_m(self.lon2d, self.lat2d, self.projection)
        px, py = self.projection.forward(lon.ravel(), lat.ravel())
        dist, k = self._tree.query(np.column_stack([px, py]))
        return dist <= self._max_step, k

    def nearest(self, values, lon, lat):
        """Value of the grid cell holding each point (piecewise constant, conservative:
        integrating it over a region gives the cell sum), NaN outside the grid."""
        lon = np.asarray(lon, np.float64)
        lat = np.asarray(lat, np.float64)
        if not self.separable:
            near, k = self._nearest_node(lon, lat)
            result = np.where(near, values.ravel()[np.minimum(k, values.size - 1)], np.nan)
            return result.reshape(lon.shape)
        grid = self._orient(values)
        i, out_x = _nearest_index(self.lon1d, lon)
        j, out_y = _nearest_index(self.lat1d, lat)
        result = grid[j, i]
        return np.where(out_x | out_y, np.nan, result)

    def covers(self, lon, lat) -> np.ndarray:
        """Whether each point lies on the grid: inside its outer cell edges (a separable
        grid), or within 1.5 grid steps of a node (a curvilinear one)."""
        lon = np.asarray(lon, np.float64)
        lat = np.asarray(lat, np.float64)
        if not self.separable:
            return self._nearest_node(lon, lat)[0].reshape(lon.shape)
        _, out_x = _nearest_index(self.lon1d, lon)
        _, out_y = _nearest_index(self.lat1d, lat)
        return ~(out_x | out_y)

    def sample(self, values, lon, lat):
        lon = np.asarray(lon, np.float64)
        lat = np.asarray(lat, np.float64)
        if not self.separable:
            from scipy.interpolate import LinearNDInterpolator

            valid = np.isfinite(values.ravel())
            if valid.sum() < 3:
                return np.full(lon.shape, np.nan)
            interpolator = LinearNDInterpolator(self.node_xy[valid], values.ravel()[valid])
            return interpolator(*self.projection.forward(lon, lat))
        grid = self._orient(values)
        i0, wx, out_x = _axis_weights(self.lon1d, lon)
        j0, wy, out_y = _axis_weights(self.lat1d, lat)
        ny, nx = grid.shape
        i1 = np.minimum(i0 + 1, nx - 1)
        j1 = np.minimum(j0 + 1, ny - 1)
        total = np.zeros(lon.shape)
        weight = np.zeros(lon.shape)
        for jj, wj in ((j0, 1.0 - wy), (j1, wy)):
            for ii, wi in ((i0, 1.0 - wx), (i1, wx)):
                v = grid[jj, ii]
                ok = np.isfinite(v)
                w = np.where(ok, wj * wi, 0.0)
                total += np.where(ok, v, 0.0) * w
                weight += w
        # a weight-sum above 1e-12 means at least one valid neighbour carries weight
        result = np.where(weight > 1e-12, total / np.maximum(weight, 1e-300), np.nan)
        result[out_x | out_y] = np.nan
        return result


def _monotonic(axis) -> bool:
    d = np.diff(axis)
    return bool(axis.size == 1 or np.all(d > 0) or np.all(d < 0))


def _nearest_index(axis, points):
    """Index of the cell (edges halfway between nodes) holding each point on an
    increasing axis, and whether the point lies outside the outer cell edges."""
    n = axis.size
    if n == 1:
        return np.zeros(points.shape, np.int64), ~np.isfinite(points)
    edges = np.concatenate([[axis[0] - 0.5 * (axis[1] - axis[0])], 0.5 * (axis[1:] + axis[:-1]),
                            [axis[-1] + 0.5 * (axis[-1] - axis[-2])]])
    safe = np.where(np.isfinite(points), points, edges[0] - 1.0)
    index = np.searchsorted(edges, safe, side="right") - 1
    out = (index < 0) | (index >= n)
    return np.clip(index, 0, n - 1), out


def _axis_weights(axis, points):
    """Lower index, upper weight and out-of-range flag of points on an increasing axis
    (half a spacing of extrapolation allowed at each end, where the edge value is used)."""
    n = axis.size
    if n == 1:
        return np.zeros(points.shape, np.int64), np.zeros(points.shape), np.zeros(points.shape, bool)
    half_first, half_last = 0.5 * (axis[1] - axis[0]), 0.5 * (axis[-1] - axis[-2])
    out = (points < axis[0] - half_first) | (points > axis[-1] + half_last) | ~np.isfinite(points)
    clamped = np.clip(np.where(np.isfinite(points), points, axis[0]), axis[0], axis[-1])
    index = np.clip(np.searchsorted(axis, clamped, side="right") - 1, 0, n - 2)
    weight = (clamped - axis[index]) / (axis[index + 1] - axis[index])
    return index, weight, out


def _grid_step_m(lon2d, lat2d, projection) -> float:
    """Median distance between neighbouring ice-grid nodes, m."""
    x, y = projection.forward(lon2d, lat2d)
    steps = []
    if x.shape[1] > 1:
        steps.append(np.hypot(np.diff(x, axis=1), np.diff(y, axis=1)).ravel())
    if x.shape[0] > 1:
        steps.append(np.hypot(np.diff(x, axis=0), np.diff(y, axis=0)).ravel())
    return float(np.median(np.concatenate(steps))) if steps else 1e9
