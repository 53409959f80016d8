"""SPH summations on neighbour lists: density, pair kernel gradients, and the
kernel-gradient correction (shared PHYSICS.md sections 1 and 3).

Index convention (PySPH style): ``k`` is the particle being evaluated (d_), ``j``
its neighbour (s_); pair arrays run parallel to the CSR ``neighbours`` array.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

from .kernels import kernel_gradient_factor, kernel_value

# LLVM fast-math flags for kernels whose inner loops are pair sums over one particle's
# neighbours: every flag of ``fastmath=True`` except "reassoc". Reassociation lets LLVM
# vectorise the 10-26 term sums with AVX-512 gathers, and with so few terms per
# particle the gathers, masks and remainder loops cost more than the sum: on the
# 50,176-particle mEVP bench the scalar loop is 2.4x (Gaussian) and 1.4x (Wendland)
# faster per pair visit (docs/bench/mevp.md). Without it the sums run in list order.
PAIR_SUM_FASTMATH = {"nnan", "ninf", "nsz", "arcp", "contract", "afn"}


@njit(cache=True, parallel=True, fastmath=True)
def mass_density_summation(x, y, mass, smoothing_length, n_query, offsets, neighbours, kind):
    """Areal mass density by summation, M_k = sum_j m_j W(x_k - x_j, l_kj), self included.

    x, y: m; mass: kg; smoothing_length: m (pair value l_kj = (l_k + l_j)/2).
    Returns M (kg/m2) for the first n_query particles. Shared PHYSICS.md section 1.
    """
    density = np.empty(n_query)
    for k in prange(n_query):
        lk = smoothing_length[k]
        total = mass[k] * kernel_value(0.0, lk, kind)
        for p in range(offsets[k], offsets[k + 1]):
            j = neighbours[p]
            dx = x[k] - x[j]
            dy = y[k] - y[j]
            total += mass[j] * kernel_value(dx * dx + dy * dy, 0.5 * (lk + smoothing_length[j]), kind)
        density[k] = total
    return density


@njit(cache=True, parallel=True, fastmath=True)
def pair_kernel_gradients(x, y, smoothing_length, n_query, offsets, neighbours, kind):
    """Pair gradients grad_k W_kj = F(r, l_kj) (x_k - x_j), in 1/m3, for every listed pair.

    Returns (dw_x, dw_y), parallel to ``neighbours``. Built once per step and reused
    by every pseudo-iteration of the stress solver (positions do not change within it).
    """
    n_pairs = neighbours.shape[0]
    dw_x = np.empty(n_pairs)
    dw_y = np.empty(n_pairs)
    for k in prange(n_query):
        lk = smoothing_length[k]
        for p in range(offsets[k], offsets[k + 1]):
            j = neighbours[p]
            dx = x[k] - x[j]
            dy = y[k] - y[j]
            factor = kernel_gradient_factor(dx * dx + dy * dy, 0.5 * (lk + smoothing_length[j]), kind)
            dw_x[p] = factor * dx
            dw_y[p] = factor * dy
    return dw_x, dw_y


@njit(cache=True, parallel=True)
def gradient_correction(x, y, mass, mass_density, n_query, offsets, neighbours, dw_x, dw_y):
    """Bonet and Lok (1999) correction matrices L_k = B_k^-1, flattened (L11, L12, L21, L22).

    B_k = sum_j (m_j / M_k) (x_j - x_k) (x) grad_k W_kj, the same weights as the
    strain-rate estimate (seed eq. 15). With G_k = sum_j (m_j/M_k)(V_j - V_k) (x) grad_k W_kj,
    the corrected gradient G_k L_k is exact for linear velocity fields. Where B_k is
    close to singular (fewer than two independent neighbour directions) L_k = I.
    """
    corr = np.empty((n_query, 4))
    for k in prange(n_query):
        b11 = 0.0
        b12 = 0.0
        b21 = 0.0
        b22 = 0.0
        inv_density = 1.0 / mass_density[k]
        for p in range(offsets[k], offsets[k + 1]):
            j = neighbours[p]
            weight = mass[j] * inv_density
            rx = x[j] - x[k]
            ry = y[j] - y[k]
            b11 += weight * rx * dw_x[p]
            b12 += weight * rx * dw_y[p]
            b21 += weight * ry * dw_x[p]
            b22 += weight * ry * dw_y[p]
        _invert_moments(k, b11, b12, b21, b22, corr)
    return corr


@njit(cache=True, inline="always")
def _invert_moments(k, b11, b12, b21, b22, corr):
    """corr[k] = B^-1 of ``gradient_correction``, or I where B is close to singular."""
    det = b11 * b22 - b12 * b21
    scale = b11 * b11 + b12 * b12 + b21 * b21 + b22 * b22
    if scale > 0.0 and abs(det) > 1e-6 * scale:
        corr[k, 0] = b22 / det
        corr[k, 1] = -b12 / det
        corr[k, 2] = -b21 / det
        corr[k, 3] = b11 / det
    else:
        corr[k, 0] = 1.0
        corr[k, 1] = 0.0
        corr[k, 2] = 0.0
        corr[k, 3] = 1.0


@njit(cache=True, parallel=True)
def velocity_gradients(u, v, mass, mass_density, n_query, offsets, neighbours, dw_x, dw_y, corr, corrected):
    """Velocity gradients of all query particles, (n_query, 4) as (u_x, u_y, v_x, v_y), 1/s."""
    mdw_x, mdw_y = mass_weighted_gradients(mass, n_query, offsets, neighbours, dw_x, dw_y)
    uv = np.empty((u.shape[0], 2))
    uv[:, 0] = u
    uv[:, 1] = v
    out = np.empty((n_query, 4))
    for k in prange(n_query):
        g = velocity_gradient_weighted(k, uv, 1.0 / mass_density[k], offsets, neighbours,
                                       mdw_x, mdw_y, corr, corrected)
        out[k, 0] = g[0]
        out[k, 1] = g[1]
        out[k, 2] = g[2]
        out[k, 3] = g[3]
    return out


@njit(cache=True, parallel=True)
def mass_weighted_gradients(mass, n_query, offsets, neighbours, dw_x, dw_y):
    """m_j grad_k W_kj (kg/m3) for every listed pair, parallel to ``neighbours``.

    Both pair sums of a pseudo-iteration (seed eqs. 13 and 15) weight the kernel
    gradient by the neighbour's mass; folding it in once per step saves one gather
    and one multiply per pair visit in every pseudo-iteration.
    """
    n_pairs = neighbours.shape[0]
    mdw_x = np.empty(n_pairs)
    mdw_y = np.empty(n_pairs)
    for k in prange(n_query):
        for p in range(offsets[k], offsets[k + 1]):
            weight = mass[neighbours[p]]
            mdw_x[p] = weight * dw_x[p]
            mdw_y[p] = weight * dw_y[p]
    return mdw_x, mdw_y


@njit(cache=True, fastmath=True, inline="always")
def velocity_gradient_weighted(k, uv, inv_density, offsets, neighbours, mdw_x, mdw_y, corr, corrected):
    """(grad V)_k = (1/M_k) sum_j m_j (V_j - V_k) (x) grad_k W_kj (seed eq. 15), times
    the correction L_k when ``corrected``, with the pair gradients already weighted,
    mdw = m_j grad_k W_kj (``mass_weighted_gradients``). ``uv[:, 0]``, ``uv[:, 1]``
    are u, v in m/s (further columns are ignored). Returns (du/dx, du/dy, dv/dx, dv/dy)
    in 1/s."""
    gxx = 0.0
    gxy = 0.0
    gyx = 0.0
    gyy = 0.0
    uk = uv[k, 0]
    vk = uv[k, 1]
    for p in range(offsets[k], offsets[k + 1]):
        j = neighbours[p]
        du = uv[j, 0] - uk
        dv = uv[j, 1] - vk
        wx = mdw_x[p]
        wy = mdw_y[p]
        gxx += du * wx
        gxy += du * wy
        gyx += dv * wx
        gyy += dv * wy
    gxx *= inv_density
    gxy *= inv_density
    gyx *= inv_density
    gyy *= inv_density
    if corrected:
        c11 = corr[k, 0]
        c12 = corr[k, 1]
        c21 = corr[k, 2]
        c22 = corr[k, 3]
        return (gxx * c11 + gxy * c21, gxx * c12 + gxy * c22,
                gyx * c11 + gyy * c21, gyx * c12 + gyy * c22)
    return gxx, gxy, gyx, gyy


@njit(cache=True, fastmath=True, inline="always")
def stress_divergence_weighted(k, q, offsets, neighbours, mdw_x, mdw_y):
    """(div sigma / M)_k = sum_j m_j (sigma_j/M_j^2 + sigma_k/M_k^2) . grad_k W_kj (seed eq. 13),
    with mdw = m_j grad_k W_kj (``mass_weighted_gradients``).

    q[:, 0], q[:, 1], q[:, 2] hold sigma11, sigma22, sigma12 / M^2 (stress in N/m, M in
    kg/m2), so the pair term needs no division; returns the acceleration (m/s2) along x and y. The pair term is
    antisymmetric in (k, j), so internal forces m_k a_k sum to zero momentum.
    """
    a11 = q[k, 0]
    a22 = q[k, 1]
    a12 = q[k, 2]
    ax = 0.0
    ay = 0.0
    for p in range(offsets[k], offsets[k + 1]):
        j = neighbours[p]
        gx = mdw_x[p]
        gy = mdw_y[p]
        t12 = q[j, 2] + a12
        ax += (q[j, 0] + a11) * gx + t12 * gy
        ay += t12 * gx + (q[j, 1] + a22) * gy
    return ax, ay


@njit(cache=True, parallel=True)
def stress_divergence_all(q11, q22, q12, mass, n_query, offsets, neighbours, dw_x, dw_y):
    """Seed eq. 13 for every query particle: returns (a_x, a_y) in m/s2."""
    mdw_x, mdw_y = mass_weighted_gradients(mass, n_query, offsets, neighbours, dw_x, dw_y)
    q = np.empty((q11.shape[0], 3))
    q[:, 0] = q11
    q[:, 1] = q22
    q[:, 2] = q12
    ax = np.empty(n_query)
    ay = np.empty(n_query)
    for k in prange(n_query):
        a = stress_divergence_weighted(k, q, offsets, neighbours, mdw_x, mdw_y)
        ax[k] = a[0]
        ay[k] = a[1]
    return ax, ay


@njit(cache=True, fastmath=True)
def _pair_gradient(xk, yk, xj, yj, lk, lj, kind):
    """grad_k W_kj of one pair, with ``pair_kernel_gradients``' arithmetic and fast-math
    flags (a separate compilation, so that its flags stay on its own instructions)."""
    dx = xk - xj
    dy = yk - yj
    factor = kernel_gradient_factor(dx * dx + dy * dy, 0.5 * (lk + lj), kind)
    return factor * dx, factor * dy


@njit(cache=True, parallel=True)
def pair_gradients_fused(x, y, smoothing_length, mass, mass_density, n_query, offsets, neighbours, kind, corrected,
                         dw_x, dw_y, mdw_x, mdw_y, corr):
    """``pair_kernel_gradients``, ``gradient_correction`` (when ``corrected``; ``corr``
    (n_query, 4) is left alone otherwise) and ``mass_weighted_gradients`` in one pass
    over the pairs, each value with the arithmetic of its own kernel, so the same to
    the bit. Written into dw_x, dw_y, mdw_x, mdw_y (at least as long as ``neighbours``:
    buffers kept from step to step, which spares the page faults of four fresh arrays
    of the pair count, and ``corr``."""
    for k in prange(n_query):
        xk = x[k]
        yk = y[k]
        lk = smoothing_length[k]
        b11 = 0.0
        b12 = 0.0
        b21 = 0.0
        b22 = 0.0
        inv_density = 1.0 / mass_density[k]
        for p in range(offsets[k], offsets[k + 1]):
            j = neighbours[p]
            gx, gy = _pair_gradient(xk, yk, x[j], y[j], lk, smoothing_length[j], kind)
            dw_x[p] = gx
            dw_y[p] = gy
            mj = mass[j]
            mdw_x[p] = mj * gx
            mdw_y[p] = mj * gy
            if corrected:
                weight = mj * inv_density
                rx = x[j] - xk
                ry = y[j] - yk
                b11 += weight * rx * gx
                b12 += weight * rx * gy
                b21 += weight * ry * gx
                b22 += weight * ry * gy
        if corrected:
            _invert_moments(k, b11, b12, b21, b22, corr)
