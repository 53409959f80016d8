"""Walls, coasts and the open boundary of the particle domain.

Coasts and walls act on the ice through mirror ghosts (Libersky et al. 1993;
Randles and Libersky 1996): every particle closer to a boundary than its kernel
support gets an image reflected across the boundary, with the same mass, density
and smoothing length, velocity V_g = Q V and stress sigma_g = Q sigma Q, where Q
is the reflection (Q = I - 2 n n^T for a boundary of unit normal n). The ghosts
complete the density summation at the coast and make the coast carry the ice
stress, so that ice piles up against it (the 1-D ridging case). In addition the
velocity component into the boundary is limited so that a particle stops at a
small margin from the coast, and any particle that still ends up on land is put
back along the coast normal: particles never enter land.

Walls are the straight sides of a closed box (x0, y0, x1, y1), with exact images
(corners included). Coasts come from a ``LandRaster``: the signed distance
s = +distance in water, -distance on land, is interpolated bilinearly, and its
gradient gives the local normal.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .boundaries_raster import LandRaster

OUTSIDE = 1e12   # m, signed distance reported outside the raster (counts as open water)
PUSH_PASSES = 4  # re-checks of a particle pushed off land (a corner can need more than one)


@njit(cache=True)
def _bilinear_at(field, fx, fy, nx, ny):
    """Bilinear value of ``field`` at fractional cell-centre coordinates (fx, fy),
    clamped to the raster's edge cells."""
    i0 = min(max(int(math.floor(fx)), 0), max(nx - 2, 0))
    j0 = min(max(int(math.floor(fy)), 0), max(ny - 2, 0))
    i1 = min(i0 + 1, nx - 1)
    j1 = min(j0 + 1, ny - 1)
    tx = min(max(fx - i0, 0.0), 1.0)
    ty = min(max(fy - j0, 0.0), 1.0)
    return ((1 - tx) * (1 - ty) * field[j0, i0] + tx * (1 - ty) * field[j0, i1]
            + (1 - tx) * ty * field[j1, i0] + tx * ty * field[j1, i1])


@njit(cache=True, inline="always")
def _sample_point(xk, yk, x0, y0, dx, dy, signed, grad_x, grad_y):
    """(s, n_x, n_y) at one point (see ``coast_sample``)."""
    ny, nx = signed.shape
    if not (xk >= x0 and xk < x0 + nx * dx and yk >= y0 and yk < y0 + ny * dy):
        return OUTSIDE, 0.0, 0.0
    fx = (xk - x0) / dx - 0.5
    fy = (yk - y0) / dy - 0.5
    s = _bilinear_at(signed, fx, fy, nx, ny)
    n_x, n_y = _normal_at(fx, fy, nx, ny, grad_x, grad_y)
    return s, n_x, n_y


@njit(cache=True, inline="always")
def _normal_at(fx, fy, nx, ny, grad_x, grad_y):
    """The unit normal into land -grad s / |grad s| at fractional cell-centre coordinates
    (fx, fy) inside the raster ((0, 0) where the gradient vanishes)."""
    gx = _bilinear_at(grad_x, fx, fy, nx, ny)
    gy = _bilinear_at(grad_y, fx, fy, nx, ny)
    norm = math.hypot(gx, gy)
    if norm > 0:
        return -gx / norm, -gy / norm
    return 0.0, 0.0


@njit(cache=True, inline="always")
def _distance_point(xk, yk, x0, y0, dx, dy, signed):
    """(s, fx, fy): the signed distance of ``_sample_point`` alone, and the fractional
    cell-centre coordinates for ``_normal_at`` (s = OUTSIDE, fx = NaN outside the raster).
    The kernels below sample the normal only where the distance says it can matter:
    most particles are far from the coast."""
    ny, nx = signed.shape
    if not (xk >= x0 and xk < x0 + nx * dx and yk >= y0 and yk < y0 + ny * dy):
        return OUTSIDE, math.nan, math.nan
    fx = (xk - x0) / dx - 0.5
    fy = (yk - y0) / dy - 0.5
    return _bilinear_at(signed, fx, fy, nx, ny), fx, fy


#: a particle's velocity into the coast V . n is at most |V| (1 + a few 1e-16) for a unit
#: normal; a cap above |V| (1 + SPEED_SLACK) cannot be exceeded, and the normal is not sampled
SPEED_SLACK = 1e-9


@njit(cache=True)
def coast_sample(x, y, x0, y0, dx, dy, signed, grad_x, grad_y, s_out, nx_out, ny_out):
    """Signed distance s (m) and unit normal into land (n_x, n_y) at the points, in place:
    s by bilinear interpolation of ``signed`` between cell centres, n = -grad s / |grad s|
    from the bilinear gradient fields (0 where the gradient vanishes); outside the raster
    s = OUTSIDE and n = 0. One pass, no temporaries (small particle sets call it a few
    times per step)."""
    for k in range(x.shape[0]):
        s_out[k], nx_out[k], ny_out[k] = _sample_point(x[k], y[k], x0, y0, dx, dy, signed, grad_x, grad_y)


@njit(cache=True)
def coast_limit_velocity(x, y, u, v, margin, dt, x0, y0, dx, dy, signed, grad_x, grad_y, limited):
    """Velocity into the coast capped so that a particle reaches at most the margin within
    dt: with V_n = V . n and cap = (s - margin) / dt, V -= max(V_n - cap, 0) n where the
    normal is defined (|n| > 0.5); limited[k] set where capped (in place)."""
    ny, nx = signed.shape
    for k in range(x.shape[0]):
        s, fx, fy = _distance_point(x[k], y[k], x0, y0, dx, dy, signed)
        cap = (s - margin[k]) / dt
        if cap > math.hypot(u[k], v[k]) * (1.0 + SPEED_SLACK):
            continue                       # cannot reach the margin within dt: unchanged
        nxk, nyk = (0.0, 0.0) if math.isnan(fx) else _normal_at(fx, fy, nx, ny, grad_x, grad_y)
        normal = u[k] * nxk + v[k] * nyk
        hit = normal > cap and math.hypot(nxk, nyk) > 0.5
        excess = normal - cap if hit else 0.0
        u[k] = u[k] - excess * nxk
        v[k] = v[k] - excess * nyk
        if hit:
            limited[k] = True


@njit(cache=True)
def coast_enforce_positions(x, y, margin, passes, x0, y0, dx, dy, signed, grad_x, grad_y):
    """Particles closer to land than margin / 2 (or on it) pushed back along the normal to
    the margin, s -> margin, re-checked up to ``passes`` times (in place)."""
    ny, nx = signed.shape
    for k in range(x.shape[0]):
        for _ in range(passes):
            s, fx, fy = _distance_point(x[k], y[k], x0, y0, dx, dy, signed)
            if not s < 0.5 * margin[k]:
                break
            nxk, nyk = _normal_at(fx, fy, nx, ny, grad_x, grad_y)
            if not math.hypot(nxk, nyk) > 0.5:
                break
            push = margin[k] - s
            x[k] -= push * nxk
            y[k] -= push * nyk


@njit(cache=True)
def coast_ghost_candidates(x, y, radius, x0, y0, dx, dy, signed, grad_x, grad_y, s_out, nx_out, ny_out, mask):
    """``coast_sample`` at the points, and mask[k] = s < radius[k] with a defined normal
    (|n| > 0.5): the particles that get a mirror ghost across the coast. Returns their
    number."""
    count = 0
    for k in range(x.shape[0]):
        s, nxk, nyk = _sample_point(x[k], y[k], x0, y0, dx, dy, signed, grad_x, grad_y)
        s_out[k] = s
        nx_out[k] = nxk
        ny_out[k] = nyk
        near = s < radius[k] and math.hypot(nxk, nyk) > 0.5
        mask[k] = near
        if near:
            count += 1
    return count


@njit(cache=True)
def coast_ghosts(x, y, radius, x0, y0, dx, dy, signed, grad_x, grad_y):
    """Mirror ghosts across the coast of the points within ``radius`` (m, per point) of
    it, with a defined normal (|n| > 0.5): x_g = x + 2 s n (s the signed distance, n the
    unit normal into land) and the reflection Q = I - 2 n n^T as (Q11, Q12, Q22).
    Returns (parent int64, x_g, y_g, Q (n_g, 3)) in point order; the same arithmetic,
    in the same order, as the numpy x + 2 s n and I - 2 n n^T over the points that
    ``coast_ghost_candidates`` marks (tests/solver/test_small_sets.py)."""
    n = x.shape[0]
    s_all = np.empty(n)
    nx_all = np.empty(n)
    ny_all = np.empty(n)
    near = np.empty(n, np.bool_)
    rows, cols = signed.shape
    count = 0
    for k in range(n):      # coast_ghost_candidates, the normal sampled only within the radius
        s, fx, fy = _distance_point(x[k], y[k], x0, y0, dx, dy, signed)
        close = s < radius[k]
        if close:
            nxk, nyk = _normal_at(fx, fy, cols, rows, grad_x, grad_y)
            close = math.hypot(nxk, nyk) > 0.5
            s_all[k] = s
            nx_all[k] = nxk
            ny_all[k] = nyk
        near[k] = close
        if close:
            count += 1
    parent = np.empty(count, np.int64)
    gx = np.empty(count)
    gy = np.empty(count)
    reflection = np.empty((count, 3))
    g = 0
    for k in range(n):
        if not near[k]:
            continue
        s = s_all[k]
        nxk = nx_all[k]
        nyk = ny_all[k]
        parent[g] = k
        gx[g] = x[k] + 2 * s * nxk
        gy[g] = y[k] + 2 * s * nyk
        reflection[g, 0] = 1 - 2 * nxk * nxk
        reflection[g, 1] = -2 * nxk * nyk
        reflection[g, 2] = 1 - 2 * nyk * nyk
        g += 1
    return parent, gx, gy, reflection


@njit(cache=True)
def outside_box(x, y, x0, y0, x1, y1, out):
    """out[k] = the point is outside [x0, x1] x [y0, y1] or not finite (in place)."""
    for k in range(x.shape[0]):
        xk = x[k]
        yk = y[k]
        out[k] = (xk < x0 or xk > x1 or yk < y0 or yk > y1 or not math.isfinite(xk)
                  or not math.isfinite(yk))


class CoastField:
    """Signed distance to the coast (m) and the unit normal pointing into land, at points."""

    def __init__(self, land: LandRaster):
        mask = np.asarray(land.land)
        distance = np.asarray(land.distance, dtype=np.float64)
        if mask.ndim != 2 or mask.shape != distance.shape:
            raise ValueError(f"LandRaster.land {mask.shape} and LandRaster.distance {distance.shape} "
                             f"must be 2-D arrays of the same shape")
        if not np.all(np.isfinite(distance)):
            raise ValueError("LandRaster.distance holds non-finite values")
        self.land = land
        self.signed = np.where(mask.astype(bool), -distance, distance)
        if min(mask.shape) >= 2:
            grad_y, grad_x = np.gradient(self.signed, land.dy, land.dx)
        else:
            grad_y = np.zeros_like(self.signed)
            grad_x = np.zeros_like(self.signed)
        self.grad_x = grad_x
        self.grad_y = grad_y
        self.any_land = bool(mask.any())

    def inside(self, x, y):
        land = self.land
        ny, nx = self.signed.shape
        return ((x >= land.x0) & (x < land.x0 + nx * land.dx)
                & (y >= land.y0) & (y < land.y0 + ny * land.dy))

    def sample(self, x, y):
        """(s, n_x, n_y): signed distance (m; +water, -land, OUTSIDE = 1e12 outside the
        raster) and unit normal into land, by ``coast_sample``."""
        x = np.ascontiguousarray(x, dtype=np.float64)
        y = np.ascontiguousarray(y, dtype=np.float64)
        s = np.empty(x.shape)
        nx_out = np.empty(x.shape)
        ny_out = np.empty(x.shape)
        if not self.any_land:
            s.fill(OUTSIDE)
            nx_out.fill(0.0)
            ny_out.fill(0.0)
            return s, nx_out, ny_out
        coast_sample(x.reshape(-1), y.reshape(-1), *self.raster_args(), s.reshape(-1), nx_out.reshape(-1),
                     ny_out.reshape(-1))
        return s, nx_out, ny_out

    def raster_args(self):
        """(x0, y0, dx, dy, signed, grad_x, grad_y): the raster as the kernels take it."""
        land = self.land
        return (float(land.x0), float(land.y0), float(land.dx), float(land.dy), self.signed, self.grad_x,
                self.grad_y)


class Boundaries:
    """Closed walls, coast and open boundary acting on the working particles.

    walls: (x0, y0, x1, y1) m of a closed box, or None.
    land: LandRaster or None.
    open_boundary: (x0, y0, x1, y1) m; particles outside are retired, or None.
    margin_fraction: closest approach to a wall or coast, as a fraction of the
        particle's smoothing length (0.05).
    """

    def __init__(self, walls=None, land: LandRaster | None = None, open_boundary=None,
                 margin_fraction: float = 0.05):
        for name, box in (("walls", walls), ("open_boundary", open_boundary)):
            if box is not None:
                if len(box) != 4 or not all(np.isfinite(box)) or not (box[2] > box[0] and box[3] > box[1]):
                    raise ValueError(f"{name} must be (x0, y0, x1, y1) in metres with x1 > x0 and y1 > y0, "
                                     f"got {box!r}")
        self.walls = None if walls is None else tuple(float(b) for b in walls)
        self.open_boundary = None if open_boundary is None else tuple(float(b) for b in open_boundary)
        self.coast = CoastField(land) if land is not None else None
        self.margin_fraction = float(margin_fraction)

    def ghosts(self, x, y, radius):
        """Mirror ghosts of the points (x, y) within ``radius`` (m, per point) of a boundary.

        Returns (parent int64, ghost_x, ghost_y, reflection (n, 3) as Q11, Q12, Q22)."""
        coast = None
        if self.coast is not None and self.coast.any_land:
            # one compiled pass (``coast_ghosts``), after the walls' ghosts when there are walls
            coast = coast_ghosts(np.ascontiguousarray(x, np.float64), np.ascontiguousarray(y, np.float64),
                                 np.ascontiguousarray(np.broadcast_to(radius, np.shape(x)), dtype=np.float64),
                                 *self.coast.raster_args())
            if self.walls is None:
                return coast
        parents, gxs, gys, refl = [], [], [], []

        def add(mask, gx, gy, q11, q12, q22):
            idx = np.flatnonzero(mask)
            if idx.size:
                parents.append(idx)
                gxs.append(np.broadcast_to(gx, x.shape)[idx])
                gys.append(np.broadcast_to(gy, x.shape)[idx])
                refl.append(np.column_stack([np.broadcast_to(q11, x.shape)[idx],
                                             np.broadcast_to(q12, x.shape)[idx],
                                             np.broadcast_to(q22, x.shape)[idx]]))

        if self.walls is not None:
            x0, y0, x1, y1 = self.walls
            near_x = [(x - x0 < radius, 2 * x0 - x), (x1 - x < radius, 2 * x1 - x)]
            near_y = [(y - y0 < radius, 2 * y0 - y), (y1 - y < radius, 2 * y1 - y)]
            for mask, gx in near_x:
                add(mask, gx, y, -1.0, 0.0, 1.0)
            for mask, gy in near_y:
                add(mask, x, gy, 1.0, 0.0, -1.0)
            for mask_x, gx in near_x:
                for mask_y, gy in near_y:
                    add(mask_x & mask_y, gx, gy, -1.0, 0.0, -1.0)
        if coast is not None and coast[0].size:
            for kept, part in zip((parents, gxs, gys, refl), coast):
                kept.append(part)
        if not parents:
            return np.zeros(0, np.int64), np.zeros(0), np.zeros(0), np.zeros((0, 3))
        return (np.concatenate(parents).astype(np.int64), np.concatenate(gxs), np.concatenate(gys),
                np.ascontiguousarray(np.concatenate(refl)))

    def limit_velocity(self, x, y, u, v, smoothing_length, dt):
        """Remove the velocity into a wall or coast beyond what brings a particle to the
        margin within dt (in place). Returns the number of particles limited."""
        limited = np.zeros(x.shape, bool)
        margin = self.margin_fraction * smoothing_length
        if self.walls is not None:
            x0, y0, x1, y1 = self.walls
            for pos, vel, lo, hi in ((x, u, x0, x1), (y, v, y0, y1)):
                low_cap = (lo + margin - pos) / dt
                high_cap = (hi - margin - pos) / dt
                hit_low = vel < low_cap
                hit_high = vel > high_cap
                vel[hit_low] = low_cap[hit_low]
                vel[hit_high] = high_cap[hit_high]
                limited |= hit_low | hit_high
        if self.coast is not None and self.coast.any_land:
            coast_limit_velocity(x, y, u, v, margin, float(dt), *self.coast.raster_args(), limited)
        return int(np.count_nonzero(limited))

    def enforce_positions(self, x, y, smoothing_length):
        """Put any particle on land or beyond a wall back into water (in place)."""
        margin = self.margin_fraction * smoothing_length
        if self.walls is not None:
            x0, y0, x1, y1 = self.walls
            np.clip(x, x0 + margin, x1 - margin, out=x)
            np.clip(y, y0 + margin, y1 - margin, out=y)
        if self.coast is not None and self.coast.any_land:
            coast_enforce_positions(x, y, margin, PUSH_PASSES, *self.coast.raster_args())

    def outside_open_boundary(self, x, y):
        """Boolean mask of points outside the open boundary (to be retired)."""
        if self.open_boundary is None:
            return np.zeros(x.shape, bool)
        x0, y0, x1, y1 = self.open_boundary
        out = np.empty(x.shape, np.bool_)
        outside_box(np.ascontiguousarray(x, np.float64).reshape(-1), np.ascontiguousarray(y, np.float64).reshape(-1),
                    x0, y0, x1, y1, out.reshape(-1))
        return out
