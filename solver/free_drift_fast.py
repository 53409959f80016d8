"""Fused free-drift step: the whole step of ``DynamicsModel.step`` for free drift on
reused (Verlet-skin) neighbour lists in two numba passes over the particles.

The general step gathers, checks and scatters every array with numpy around cheap
kernels (about 15 ms of bookkeeping per step for 100,000 particles). Free drift has
no particle interaction in its momentum balance (div sigma = 0, and A cancels in
tau / M), so one pass per particle i (in state order; the neighbour lists and the
workspace are in cell order, k with i = idx[k]) can do all of it:

  pass 1 (``free_drift_pass``), reductions over the alive particles:
    - the state checks of ``DynamicsModel._check_state`` (finite x, y, lat, u, v,
      mass, h, l, l0; mass, h, l0 > 0) and the forcing checks (finite winds,
      currents, their tendencies, and the sea-surface slope for tilt "ssh"), counted;
    - whether the cached lists still describe the state (alive, positions, mass and
      floe thickness unchanged since the end of the previous step);
    - the CFL number max |V^n| dt / l that decides about substeps;
    - the forcing: f = 2 Omega sin(lat) (cached per particle while lat is unchanged),
      tilt (from currents: dU_w/dt + f k x U_w; from the sea-surface height: -g grad xi;
      or none), b = tilt + rho_a C_a |U_a| U_a / (rho_i h), and the current at the
      end of the step U_w + (dt/2) dU_w/dt (``solver.momentum``);
    - the free-drift update ``solver.momentum.free_drift_velocity`` (drag speed at the
      new velocity, by Newton), exactly as ``solver.momentum.free_drift_update``;
    - x^{n+1} = x^n + dt V^{n+1}, the largest displacement since the lists were
      built and in this step, the bounding box of the displacements since the build
      (Verlet skin, ``solver.neighbours.skin_displacement``), and the count outside the
      open boundary.
    Nothing is written to the particle state, so the caller can still fall back to
    the general step (or raise its error) when a count is not zero.
  pass 2 (``free_drift_commit``): scatter x, y, u, v and zero stress into the state,
    the cache of positions and the workspace, and on refresh steps the smoothing
    length l = l0 clip((M0 / M)^(1/2)) (seed eq. 10) with its CFL number.
The density summation is the model's (``solver.small_sets``: serial below
``parallel_threshold``) on the existing lists, called on refresh steps only (every ``derived_interval`` steps).

Pass 1's fastmath is ``solver.momentum.FREE_DRIFT_FASTMATH``: every LLVM flag except nnan and
ninf, so that the finiteness checks are not folded away, and reassoc, which with contract made
the pass 2-3x slower (docs/bench/free-drift-machine.md); its arithmetic is that of the general path (the tests
compare the two to rounding). Pass 2 has no fastmath: its l is bit-identical to
``DynamicsModel._update_smoothing_length``.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .blocks import block_count, block_range
from .diagnostics import StepDiagnostics, fill_totals
from .errors import UnstableError
from .momentum import FREE_DRIFT_FASTMATH, free_drift_velocity
from .neighbours import skin_displacement
from .rheology.free_drift import FreeDrift
from .serial import serial_twin

FASTMATH = FREE_DRIFT_FASTMATH
TILT_NONE, TILT_FROM_CURRENTS, TILT_SSH = 0, 1, 2


@njit(cache=True, parallel=True, fastmath=FASTMATH)
def free_drift_pass(member, alive, x, y, lat, u, v, mass, floe, sl, ref_sl,
                    cache_x, cache_y, cache_mass, cache_floe, x_built, y_built, lat_seen, coriolis,
                    u_air, v_air, u_water, v_water, dudt, dvdt, ssh_x, ssh_y, tilt_mode,
                    two_omega, gravity, air_coefficient, water_coefficient, cos_turn, sin_turn,
                    dt, box, use_box, out_x, out_y, out_u, out_v):
    """Pass 1 (see the module docstring), in state order: every array is indexed by the
    particle's state index i, ``member`` marks the particles the lists were built for.
    Writes the new positions and velocities of the alive members into out_x, out_y,
    out_u, out_v.

    Returns (bad_state, bad_forcing, stale, bad_velocity, outside, cfl_before, cfl_after,
    moved_since_build, moved_this_step, min_dx, max_dx, min_dy, max_dy, residual, energy2,
    total_mass, momentum_x, momentum_y): counts of particles, the CFL numbers max |V| dt / l
    with V^n and V^{n+1} and the current l (1), displacements (m: the largest since the lists
    were built and in this step, and the bounding box of those since the build), the sum of
    squared last Newton changes of the drag speed (m2/s2), sum m |V^{n+1}|^2 (J, twice the kinetic
    energy), sum m (kg) and sum m V^{n+1} (kg m/s).
    """
    n = member.shape[0]
    bad_state = 0
    bad_forcing = 0
    stale = 0
    bad_velocity = 0
    outside = 0
    cfl_before = 0.0
    cfl_after = 0.0
    moved_since_build = 0.0
    moved_this_step = 0.0
    residual = 0.0
    energy2 = 0.0
    total_mass = 0.0
    momentum_x = 0.0
    momentum_y = 0.0
    min_dx = math.inf
    max_dx = -math.inf
    min_dy = math.inf
    max_dy = -math.inf
    deg = math.pi / 180.0
    half_dt = 0.5 * dt
    blocks = block_count(n)
    sums = np.zeros((blocks, 5))  # residual, energy2, total mass, momentum x, y: added in block order
    extremes = np.empty((blocks, 8))
    counts = np.zeros((blocks, 5), np.int64)
    for b in prange(blocks):
        b_bad_state = 0
        b_bad_forcing = 0
        b_stale = 0
        b_bad_velocity = 0
        b_outside = 0
        b_cfl_before = 0.0
        b_cfl_after = 0.0
        b_moved_since_build = 0.0
        b_moved_this_step = 0.0
        b_residual = 0.0
        b_energy2 = 0.0
        b_total_mass = 0.0
        b_momentum_x = 0.0
        b_momentum_y = 0.0
        b_min_dx = math.inf
        b_max_dx = -math.inf
        b_min_dy = math.inf
        b_max_dy = -math.inf
        lo, hi_i = block_range(b, n)
        for i in range(lo, hi_i):
            if alive[i] != member[i]:
                b_stale += 1
            if not (alive[i] and member[i]):
                continue
            xi = x[i]
            yi = y[i]
            ui = u[i]
            vi = v[i]
            mi = mass[i]
            hi = floe[i]
            li = sl[i]
            lat_i = lat[i]
            if not (math.isfinite(xi) and math.isfinite(yi) and math.isfinite(lat_i) and math.isfinite(ui)
                    and math.isfinite(vi) and math.isfinite(mi) and math.isfinite(hi) and math.isfinite(li)
                    and math.isfinite(ref_sl[i]) and mi > 0.0 and hi > 0.0 and ref_sl[i] > 0.0):
                b_bad_state += 1
            if xi != cache_x[i] or yi != cache_y[i] or mi != cache_mass[i] or hi != cache_floe[i]:
                b_stale += 1
            ua = u_air[i]
            va = v_air[i]
            uw = u_water[i]
            vw = v_water[i]
            du = dudt[i]
            dv = dvdt[i]
            if not (math.isfinite(ua) and math.isfinite(va) and math.isfinite(uw) and math.isfinite(vw)
                    and math.isfinite(du) and math.isfinite(dv)):
                b_bad_forcing += 1
            inv_l2 = 1.0 / (li * li)
            b_cfl_before = max(b_cfl_before, (ui * ui + vi * vi) * inv_l2)
            if lat_i != lat_seen[i]:
                lat_seen[i] = lat_i
                coriolis[i] = two_omega * math.sin(lat_i * deg)
            f = coriolis[i]
            if tilt_mode == TILT_FROM_CURRENTS:
                tilt_x = du - f * vw
                tilt_y = dv + f * uw
            elif tilt_mode == TILT_SSH:
                gx = ssh_x[i]
                gy = ssh_y[i]
                if not (math.isfinite(gx) and math.isfinite(gy)):
                    b_bad_forcing += 1
                tilt_x = -gravity * gx
                tilt_y = -gravity * gy
            else:
                tilt_x = 0.0
                tilt_y = 0.0
            scale = air_coefficient * math.sqrt(ua * ua + va * va) / hi
            bx = tilt_x + scale * ua
            by = tilt_y + scale * va
            uw_end = uw + half_dt * du
            vw_end = vw + half_dt * dv
            up, vp, last = free_drift_velocity(ui, vi, bx, by, uw_end, vw_end, water_coefficient, hi, f,
                                               cos_turn, sin_turn, dt)
            b_residual += last
            if not (math.isfinite(up) and math.isfinite(vp)):
                b_bad_velocity += 1
            xn = xi + dt * up
            yn = yi + dt * vp
            out_x[i] = xn
            out_y[i] = yn
            out_u[i] = up
            out_v[i] = vp
            speed2 = up * up + vp * vp
            b_cfl_after = max(b_cfl_after, speed2 * inv_l2)
            b_energy2 += mi * speed2
            b_total_mass += mi
            b_momentum_x += mi * up
            b_momentum_y += mi * vp
            # squared displacements (libm hypot would cost 40 % of the pass); roots taken once below
            ex = xn - x_built[i]
            ey = yn - y_built[i]
            b_moved_since_build = max(b_moved_since_build, ex * ex + ey * ey)
            b_min_dx = min(b_min_dx, ex)
            b_max_dx = max(b_max_dx, ex)
            b_min_dy = min(b_min_dy, ey)
            b_max_dy = max(b_max_dy, ey)
            b_moved_this_step = max(b_moved_this_step, (xn - xi) ** 2 + (yn - yi) ** 2)
            if use_box and not (box[0] <= xn <= box[2] and box[1] <= yn <= box[3]):
                b_outside += 1
        counts[b, 0] = b_bad_state
        counts[b, 1] = b_bad_forcing
        counts[b, 2] = b_stale
        counts[b, 3] = b_bad_velocity
        counts[b, 4] = b_outside
        extremes[b, 0] = b_cfl_before
        extremes[b, 1] = b_cfl_after
        extremes[b, 2] = b_moved_since_build
        extremes[b, 3] = b_moved_this_step
        extremes[b, 4] = b_min_dx
        extremes[b, 5] = b_max_dx
        extremes[b, 6] = b_min_dy
        extremes[b, 7] = b_max_dy
        sums[b, 0] = b_residual
        sums[b, 1] = b_energy2
        sums[b, 2] = b_total_mass
        sums[b, 3] = b_momentum_x
        sums[b, 4] = b_momentum_y
    # combined in block order after the loop (no parfor reduction: numba's reduction
    # analysis does not follow the per-block accumulators)
    for b in range(blocks):
        bad_state += counts[b, 0]
        bad_forcing += counts[b, 1]
        stale += counts[b, 2]
        bad_velocity += counts[b, 3]
        outside += counts[b, 4]
        cfl_before = max(cfl_before, extremes[b, 0])
        cfl_after = max(cfl_after, extremes[b, 1])
        moved_since_build = max(moved_since_build, extremes[b, 2])
        moved_this_step = max(moved_this_step, extremes[b, 3])
        min_dx = min(min_dx, extremes[b, 4])
        max_dx = max(max_dx, extremes[b, 5])
        min_dy = min(min_dy, extremes[b, 6])
        max_dy = max(max_dy, extremes[b, 7])
        residual += sums[b, 0]
        energy2 += sums[b, 1]
        total_mass += sums[b, 2]
        momentum_x += sums[b, 3]
        momentum_y += sums[b, 4]
    return (bad_state, bad_forcing, stale, bad_velocity, outside, dt * math.sqrt(cfl_before),
            dt * math.sqrt(cfl_after), math.sqrt(moved_since_build), math.sqrt(moved_this_step), min_dx, max_dx,
            min_dy, max_dy, residual, energy2, total_mass, momentum_x, momentum_y)


@njit(cache=True, parallel=True)
def free_drift_commit(member, position, new_x, new_y, new_u, new_v, density, x, y, u, v, s11, s22, s12, sl,
                      ref_sl, ref_density, state_x, state_y, cache_x, cache_y, work_x, work_y, update_smoothing,
                      variable_smoothing, low, high, dt):
    """Pass 2: scatter the step into the state (state order, the members only), into
    the state-order position cache (state_x, state_y) and, in the same loop, into the
    cell-order cache and workspace positions (k = position[i], the inverse of the model's
    cell order idx[k] = i); when ``update_smoothing`` (a refreshed density, cell order), set
    l = l0 clip((M0 / M)^(1/2), low, high) (seed eq. 10; l = l0 without variable
    smoothing). Returns the CFL number max |V| dt / l with the new l (0 without the
    update). No fastmath: l is the same to the bit as
    ``DynamicsModel._update_smoothing_length`` gives."""
    cfl = 0.0
    for i in prange(member.shape[0]):
        if not member[i]:
            continue
        xi = new_x[i]
        yi = new_y[i]
        x[i] = xi
        y[i] = yi
        u[i] = new_u[i]
        v[i] = new_v[i]
        # free drift leaves the stress at zero: written only where it is not (a read
        # costs less memory traffic than a write)
        if s11[i] != 0.0 or s22[i] != 0.0 or s12[i] != 0.0:
            s11[i] = 0.0
            s22[i] = 0.0
            s12[i] = 0.0
        state_x[i] = xi
        state_y[i] = yi
        # the cell-order copies (k = position[i]) in the same loop: one parallel region
        k = position[i]
        cache_x[k] = xi
        cache_y[k] = yi
        work_x[k] = xi
        work_y[k] = yi
        if update_smoothing:
            if variable_smoothing:
                li = ref_sl[i] * min(max(math.sqrt(ref_density[i] / density[k]), low), high)
            else:
                li = ref_sl[i]
            sl[i] = li
            cfl = max(cfl, math.sqrt(new_u[i] * new_u[i] + new_v[i] * new_v[i]) * dt / li)
    return cfl


free_drift_pass_serial = serial_twin(free_drift_pass, fastmath=FASTMATH)
free_drift_commit_serial = serial_twin(free_drift_commit)

_FORCING = ("u_air", "v_air", "u_water", "v_water", "dudt_water", "dvdt_water")
_TILT = {"none": TILT_NONE, "from-currents": TILT_FROM_CURRENTS, "ssh": TILT_SSH}
_NO_BOX = np.zeros(4)


def _forcing_arrays(tilt: str, forcing, n: int) -> list | None:
    """The forcing arrays as contiguous float64, or None if one is missing or of the
    wrong shape (the general step then raises the error that names it)."""
    names = _FORCING + (("ssh_grad_x", "ssh_grad_y") if tilt == "ssh" else ())
    arrays = []
    for name in names:
        arr = getattr(forcing, name)
        if arr is None or np.shape(arr) != (n,):
            return None
        arrays.append(np.ascontiguousarray(arr, dtype=np.float64))
    if tilt != "ssh":
        arrays += [np.zeros(0), np.zeros(0)]
    return arrays


_CACHED = ("x", "y", "mass", "floe_thickness", "x_built", "y_built")


def _scratch(c: dict, n_state: int) -> dict:
    """The state-order copies of the model's cell-order cache that the passes read
    (sequential access: the cell-order gathers cost a third of pass 1), rebuilt when the
    general step or a refresh replaced a cached array. Non-members hold NaN."""
    scratch = c.get("fused")
    if scratch is not None and all(scratch["sources"][name] is c[name] for name in _CACHED):
        return scratch
    idx = c["index"]
    fresh = {"member": np.zeros(n_state, np.bool_), "position": np.full(n_state, -1, np.int64),
             "sources": {name: c[name] for name in _CACHED}, "next": np.empty((4, n_state)),
             "lat": np.full(n_state, np.nan), "coriolis": np.zeros(n_state)}
    if scratch is not None:    # f = 2 Omega sin(lat) per state index stays valid
        fresh["lat"], fresh["coriolis"] = scratch["lat"], scratch["coriolis"]
    fresh["member"][idx] = True
    fresh["position"][idx] = np.arange(idx.size)
    for name in _CACHED:
        fresh[name] = np.full(n_state, np.nan)
        fresh[name][idx] = c[name]
    c["fused"] = fresh
    return fresh


def fused_free_drift_step(model, state, forcing, dt: float) -> StepDiagnostics | None:
    """One ``DynamicsModel.step`` of free drift in the two passes above, on the model's
    cached neighbour lists (a Verlet skin, so no walls or coast). The result is that of
    the general step to rounding (tests/solver/test_free_drift_fast.py).

    Returns None, having changed nothing, when the general step must run instead: no
    cached lists, retired or externally moved particles, mass or floe thickness changed
    outside the model, substeps needed, or a failed state or forcing check (the general
    step then raises the error that names the array). Raises UnstableError when the
    velocity becomes non-finite, like the general step.

    After the update, as in ``DynamicsModel._reuse_with_skin``: the refresh counter
    advances; when a refresh is due the density is summed on the lists, or the lists
    are rebuilt if the particles have moved apart by more than skin l / 2 since they were
    built (``solver.neighbours.skin_displacement``; and
    always when particles left the open boundary).
    """
    c = model._cache
    if c is None or model.neighbour_skin <= 0 or not isinstance(model.rheology, FreeDrift):
        return None
    idx = c["index"]
    n = idx.size
    if n == 0 or n != state.n_alive or any(arr.shape != (state.n,) for arr in state.arrays().values()):
        return None
    p = model.params
    arrays = _forcing_arrays(p.tilt, forcing, state.n)
    if arrays is None:
        return None
    scratch = _scratch(c, state.n)
    nxt = scratch["next"]
    work = c["work"]
    box = model.boundaries.open_boundary
    serial = n < model.parallel_threshold
    first = free_drift_pass_serial if serial else free_drift_pass
    (bad_state, bad_forcing, stale, bad_velocity, outside, cfl_before, cfl_after, moved, step_move, min_dx, max_dx,
     min_dy, max_dy, residual, energy2, total_mass, momentum_x, momentum_y) = first(
        scratch["member"], state.alive, state.x, state.y, state.lat, state.u, state.v, state.mass,
        state.floe_thickness, state.smoothing_length, state.reference_smoothing_length, scratch["x"], scratch["y"],
        scratch["mass"], scratch["floe_thickness"], scratch["x_built"], scratch["y_built"], scratch["lat"],
        scratch["coriolis"], *arrays,
        _TILT[p.tilt], 2.0 * p.earth_rotation, p.gravity, p.air_density * p.air_drag / p.ice_density,
        work.water_coefficient, work.cos_turn, work.sin_turn, dt,
        _NO_BOX if box is None else np.array(box), box is not None, nxt[0], nxt[1], nxt[2], nxt[3])
    if stale or bad_state or bad_forcing or not cfl_before <= model.max_cfl:
        return None
    if bad_velocity:
        raise UnstableError(f"non-finite ice velocity after a {dt:g} s step with rheology "
                            f"{model.rheology.name!r}; reduce dt or use method 'mevp'")
    diag = StepDiagnostics(iterations=1, residual=math.sqrt(residual / n),
                           kinetic_energy=0.5 * energy2, total_mass=total_mass, momentum_x=momentum_x,
                           momentum_y=momentum_y, cfl=cfl_after, neighbour_count=float(work.neighbours.shape[0] / n))
    model.last_residual_history = np.zeros(1)
    # what the general step's end-of-step _prepare would do
    rebuild = refresh = False
    if outside:
        rebuild = True
    elif step_move > 0.0:       # unchanged positions: the general step keeps its cache as it is
        model._steps_since_refresh += 1
        if model._steps_since_refresh >= model.derived_interval:
            moved = skin_displacement(moved, min_dx, max_dx, min_dy, max_dy)
            rebuild = moved >= 0.5 * model.neighbour_skin * c["l_min"]
            refresh = not rebuild
    if refresh:
        model._steps_since_refresh = 0
        work.x[:n] = nxt[0][idx]
        work.y[:n] = nxt[1][idx]
        density = model._kernels(n).mass_density_summation(work.x, work.y, work.mass, work.smoothing_length, n,
                                                           work.offsets, work.neighbours, model.kind)
        model._derived(state, idx, work, density)
        c["floe_thickness"] = work.floe_thickness.copy()
    commit = free_drift_commit_serial if serial else free_drift_commit
    low, high = model.smoothing_bounds
    cfl = commit(scratch["member"], scratch["position"], nxt[0], nxt[1], nxt[2], nxt[3], work.mass_density,
                 state.x, state.y, state.u, state.v, state.s11, state.s22, state.s12, state.smoothing_length,
                 state.reference_smoothing_length, state.reference_mass_density, scratch["x"], scratch["y"], c["x"],
                 c["y"], work.x, work.y, refresh, model.variable_smoothing, low, high, dt)
    if refresh:
        diag.cfl = cfl
    if rebuild:
        _rebuild(model, state, idx, diag, dt)
    return diag


def _rebuild(model, state, idx, diag: StepDiagnostics, dt: float) -> None:
    """End of a fused step that retires particles or outgrew the skin: what the general
    step does there (retire, rebuild the lists and the density, smoothing length, totals)."""
    leaving = model.boundaries.outside_open_boundary(state.x[idx], state.y[idx])
    if leaving.any():
        gone = idx[leaving]
        state.alive[gone] = False
        diag.retired_count = int(gone.size)
        diag.retired_mass = float(state.mass[gone].sum())
    model._cache = None
    work = model._prepare(state)
    model._update_smoothing_length(state, model._cache["index"], work.mass_density[:work.n_real])
    fill_totals(diag, state, dt)
