"""The SPH sea-ice dynamics model: state in, state advanced, diagnostics out.

One call of ``DynamicsModel.step`` advances the particles by dt (seed eq. 14):
  1. neighbour lists, kernel gradients, density summation and derived fields at the
     current positions (cached from the end of the previous step when the
     positions, masses and thicknesses are unchanged);
  2. explicit forcing b = tilt + tau_a / M, then the rheology's solver for V^{n+1}
     (free drift: one semi-implicit update; viscous-plastic: mEVP/EVP/explicit
     pseudo-iterations on the fixed neighbour lists);
  3. velocity into walls and coasts limited, positions x^{n+1} = x^n + dt V^{n+1}
     (semi-implicit Euler), particles put back off land, particles outside the open
     boundary retired (alive = False, counted with their mass);
  4. density and derived fields at the new positions (so the state is consistent
     for writers), the smoothing length from seed eq. 10 for the next step.
If the step would move a particle by more than ``max_cfl`` of its smoothing length,
the step is split into equal substeps and a warning says so. Free drift on Verlet-skin
lists does 1-4 in two fused numba passes instead (``solver.free_drift_fast``), and
``checkpoint_arrays``/``restore_arrays`` carry what such a model keeps between steps.
"""
from __future__ import annotations

import math
import operator

import numba
import numpy as np

from .boundaries import PUSH_PASSES, Boundaries
from .boundaries_raster import LandRaster
from .diagnostics import StepDiagnostics, fill_totals
from .errors import StateError, UnstableError
from .forcing import DynamicsForcing
from .free_drift_fast import fused_free_drift_step
from .kernels import SUPPORT, kernel_code
from .neighbours import ROW_CAP, build_neighbours_one_pass, skin_displacement, spatial_order
from .params import IceParams
from .small_sets import (PARALLEL, SERIAL, Kernels, advance_positions, append_ghosts, begin_substep_small,
                         cache_matches, derived_fields, finish_substep_small,
                         first_bad_alive, forcing_terms, gather_alive, gather_finite, load_velocity_stress,
                         rebuild_small, scatter_smoothing_length, scatter_step, search_cell_length)
from .sph import pair_gradients_fused
from .state import ARRAY_NAMES, ParticleState
from .workspace import Workspace

SMOOTHING_PASSES = 2    # fixed-point passes of the smoothing length at a skin-list rebuild
# checked at alive particles before every step: finite, and (second tuple) > 0
FINITE_FIELDS = ("x", "y", "lat", "u", "v", "mass", "floe_thickness", "smoothing_length",
                 "reference_smoothing_length")
POSITIVE_FIELDS = ("mass", "floe_thickness", "reference_smoothing_length")
# the raster arguments of ``small_sets.rebuild_small`` where there is no coast (unread)
_NO_RASTER = (0.0, 0.0, 1.0, 1.0, np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1)))
# the state arrays the fused small-set passes read or write (float64 (n,) for them to apply)
_SMALL_FIELDS = ("x", "y", "u", "v", "s11", "s22", "s12", "smoothing_length", "mass", "floe_thickness",
                 "mass_density", "mean_thickness", "concentration")
# dynamics forcing arrays gathered at the alive particles, checked finite, every step
FORCING_FIELDS = ("u_air", "v_air", "u_water", "v_water", "dudt_water", "dvdt_water")
# the largest scratch (bytes) of the one-pass neighbour search (ROW_CAP int32 slots a particle)
# the model keeps; larger sets search in two passes
ROW_SCRATCH_BYTES = 64 * 2 ** 20
_NO_NEIGHBOURS = np.zeros(0, np.int32)
# the state's arrays in one C call each (declaration order; the finite and positive ones)
_STATE_ARRAYS = operator.attrgetter(*ARRAY_NAMES)
_FINITE_ARRAYS = operator.attrgetter(*FINITE_FIELDS)
_POSITIVE_ARRAYS = operator.attrgetter(*POSITIVE_FIELDS)


def _kept(pool: dict, name: str, size: int) -> np.ndarray:
    """The first ``size`` float64 of the pool's buffer ``name``, (re)allocated 10 % longer
    when too short."""
    buffer = pool.get(name)
    if buffer is None or buffer.shape[0] < size:
        buffer = pool[name] = np.empty(size + size // 10)
    return buffer[:size]


class DynamicsModel:
    """SPH momentum solver for sea ice (shared PHYSICS.md sections 1-3).

    params: IceParams.
    rheology: a rheology object (``solver.rheology.make_rheology``).
    kernel: "gaussian" (seed, truncated at 3 l) or "wendland" (C2, support 2 l).
    gradient_correction: Bonet-Lok correction of the strain rates (exact for linear fields).
    land: LandRaster of the coast, or None.
    open_boundary: (x0, y0, x1, y1) m; particles leaving it are retired.
    walls: (x0, y0, x1, y1) m of a closed box (idealised cases), or None.
    variable_smoothing: l_k = l0_k (M0_k / M_k)^(1/2) (seed eq. 10), else l = l0.
    smoothing_bounds: (low, high) limits on l / l0 (0.5, 4): keeps the neighbour
        count and search radius bounded where ice thins out or ridges hard.
    max_cfl: largest allowed displacement per (sub)step in units of l (0.5).
    neighbour_skin: Verlet skin as a fraction of l (None: 0.3 for free drift without
        walls or coast, else 0). Lists hold pairs within (support + skin) l and are
        reused, with the kernel re-evaluated at the new positions, until a particle
        has moved skin l / 2 by the time the density is next due; the summation's
        smoothing length is updated at rebuilds only (iterated there, see
        ``_iterate_smoothing``). Free drift with a skin runs the fused step of
        ``solver.free_drift_fast`` (the same result to rounding, much less overhead).
    derived_interval: free drift with a skin only: the density summation and the fields
        that follow from it (mass_density, mean_thickness, concentration, the ridged
        floe_thickness, and the smoothing length) are refreshed every this many steps
        and whenever mass or floe thickness changed outside the model or particles were
        retired; 1, the default: every step. The neighbour lists are checked against the
        skin, and rebuilt, only at refreshes (free drift reads them nowhere else).
        Free drift needs the density only for the ridging rule h = max(h, hbar);
        between refreshes these fields lag, so call ``refresh_derived`` before
        reading them (outputs). The error added is in docs/bench/solver.md. The
        refresh schedule and the lists are part of ``checkpoint_arrays``.
    parallel_threshold: below this many alive particles the kernels run on one thread
        (4000): launching a parallel region per pseudo-iteration costs more than the
        work for small sets (measured in docs/bench/solver.md).
    """

    def __init__(self, params: IceParams, rheology, kernel: str = "gaussian",
                 gradient_correction: bool = False, land: LandRaster | None = None,
                 open_boundary: tuple[float, float, float, float] | None = None,
                 variable_smoothing: bool = True, walls: tuple[float, float, float, float] | None = None,
                 smoothing_bounds: tuple[float, float] = (0.5, 4.0), max_cfl: float = 0.5,
                 parallel_threshold: int = 4000, neighbour_skin: float | None = None,
                 derived_interval: int = 1):
        if not isinstance(params, IceParams):
            raise TypeError(f"params must be an IceParams, got {type(params).__name__}")
        if not hasattr(rheology, "solve"):
            raise TypeError(f"rheology must be built by solver.rheology.make_rheology, got {rheology!r}")
        self.params = params
        self.rheology = rheology
        self.kernel = kernel
        self.kind = kernel_code(kernel)
        self.support = SUPPORT[self.kind]
        self.gradient_correction = bool(gradient_correction)
        self.variable_smoothing = bool(variable_smoothing)
        low, high = smoothing_bounds
        if not 0 < low <= 1 <= high:
            raise ValueError(f"smoothing_bounds must satisfy 0 < low <= 1 <= high, got {smoothing_bounds!r}")
        self.smoothing_bounds = (float(low), float(high))
        if not max_cfl > 0:
            raise ValueError(f"max_cfl must be > 0, got {max_cfl!r}")
        self.max_cfl = float(max_cfl)
        self.parallel_threshold = int(parallel_threshold)
        self.boundaries = Boundaries(walls=walls, land=land, open_boundary=open_boundary)
        self.needs_stress = bool(getattr(rheology, "needs_stress", False))
        turn = math.radians(params.water_turning_angle_deg)
        self._cos_turn = math.cos(turn)
        self._sin_turn = math.sin(turn)
        if neighbour_skin is None:
            no_ghosts = walls is None and land is None
            neighbour_skin = 0.3 if (no_ghosts and not self.needs_stress) else 0.0
        if neighbour_skin < 0 or (neighbour_skin > 0 and (walls is not None or land is not None
                                                          or self.needs_stress)):
            raise ValueError("neighbour_skin must be >= 0, and > 0 only for free drift without walls or coast "
                             f"(mirror ghosts and stress gradients are rebuilt every step), got {neighbour_skin!r}")
        self.neighbour_skin = float(neighbour_skin)
        if int(derived_interval) != derived_interval or derived_interval < 1 or (
                derived_interval > 1 and self.neighbour_skin <= 0):
            raise ValueError("derived_interval must be an integer >= 1, and > 1 only for free drift with a "
                             "neighbour skin (stress and ghosts need the density every step), "
                             f"got {derived_interval!r}")
        self.derived_interval = int(derived_interval)
        self._steps_since_refresh = 0
        self._cache: dict | None = None
        # (the state's arrays, the finite ones, the positive ones, whether compiled) as last
        # found of shape (n,) by ``_check_state``: checked again when any is replaced
        self._checked_arrays: tuple | None = None
        # the pair arrays of the large-set rebuild (neighbours, dw, mdw, correction) in two
        # sets used in turn, kept from step to step: the latest workspace stays intact
        # while the next is built, and no rebuild pays the page faults of fresh arrays
        self._pair_pools: tuple[dict, dict] = ({}, {})
        self._pool_turn = 0
        self._row_scratch = _NO_NEIGHBOURS
        self._block: np.ndarray | None = None    # the forcing block of the step under way
        # rms velocity increment (m/s) of each pseudo-iteration of the last substep
        self.last_residual_history = np.zeros(0)

    # ------------------------------------------------------------------ set-up
    def initialise(self, state: ParticleState) -> None:
        """Density summation with l = l0, reference density M0 = M, derived fields."""
        self._check_state(state)
        state.smoothing_length[:] = state.reference_smoothing_length
        self._cache = None
        work = self._prepare(state, gradients=False)
        idx = self._cache["index"]
        state.reference_mass_density[idx] = work.mass_density[:work.n_real]
        self._update_smoothing_length(state, idx, work.mass_density[:work.n_real])
        self._cache = None

    def _check_state(self, state: ParticleState) -> None:
        """Every array (n,), and the FINITE_FIELDS finite and POSITIVE_FIELDS > 0 at alive
        particles; StateError naming the first bad one. The shapes are checked when the
        state's arrays are not the very objects last found good (a replaced array is
        checked again); the values every call."""
        arrays = _STATE_ARRAYS(state)
        kept = self._checked_arrays
        if kept is None or not all(map(operator.is_, arrays, kept[0])):
            n = state.n
            for name, arr in zip(ARRAY_NAMES, arrays):
                if arr.shape != (n,):
                    raise StateError(f"ParticleState.{name} has shape {arr.shape}, expected ({n},)")
            finite = _FINITE_ARRAYS(state)
            positive = _POSITIVE_ARRAYS(state)
            compiled = state.alive.dtype == np.bool_ and all(a.dtype == np.float64 for a in finite + positive)
            kept = self._checked_arrays = (arrays, finite, positive, compiled)
        _, finite, positive, compiled = kept
        if compiled:
            bad_finite, bad_positive = first_bad_alive(state.alive, finite, positive)
        else:
            alive = state.alive.astype(bool)
            bad_finite = next((i for i, a in enumerate(finite) if not np.isfinite(a[alive]).all()), -1)
            bad_positive = next((i for i, a in enumerate(positive) if a[alive].size and not a[alive].min() > 0), -1)
        if bad_finite >= 0:
            raise StateError(f"ParticleState.{FINITE_FIELDS[bad_finite]} has non-finite values at alive particles")
        if bad_positive >= 0:
            raise StateError(f"ParticleState.{POSITIVE_FIELDS[bad_positive]} must be > 0 at alive particles")

    def _update_smoothing_length(self, state, idx, density):
        if not self.variable_smoothing:
            state.smoothing_length[idx] = state.reference_smoothing_length[idx]
            return
        low, high = self.smoothing_bounds
        arrays = (state.smoothing_length, state.reference_smoothing_length, state.reference_mass_density, density)
        if all(a.dtype == np.float64 and a.ndim == 1 for a in arrays):
            scatter_smoothing_length(*arrays, np.asarray(idx, np.int64), low, high)
            return
        ratio = np.sqrt(state.reference_mass_density[idx] / density)
        state.smoothing_length[idx] = state.reference_smoothing_length[idx] * np.clip(ratio, low, high)

    # ------------------------------------------------------------- workspace
    def _kernels(self, n: int) -> Kernels:
        """Serial compilations below ``parallel_threshold`` particles (solver.small_sets)."""
        return SERIAL if n < self.parallel_threshold else PARALLEL

    def _cache_valid(self, state) -> bool:
        c = self._cache
        if c is None:
            return False
        idx = c["index"]
        arrays = (state.x, state.y, state.mass, state.floe_thickness)
        if state.alive.dtype == np.bool_ and all(a.dtype == np.float64 and a.ndim == 1 for a in arrays):
            return bool(cache_matches(state.alive, idx, *arrays, c["x"], c["y"], c["mass"], c["floe_thickness"]))
        if idx.shape[0] != state.n_alive or not state.alive[idx].all():
            return False
        return bool((state.x[idx] == c["x"]).all() and (state.y[idx] == c["y"]).all()
                    and (state.mass[idx] == c["mass"]).all()
                    and (state.floe_thickness[idx] == c["floe_thickness"]).all())

    def _reuse_with_skin(self, state, force_refresh: bool = False) -> Workspace | None:
        """Free drift with a Verlet skin: move the workspace to the current positions on the
        old lists and refresh the density there when it is due (every ``derived_interval``
        calls, when forced, or when mass or floe thickness changed). None: the lists must
        be rebuilt (a refresh is due and the particles have moved apart by more than skin l / 2
        since they were built, ``solver.neighbours.skin_displacement``, or particles were retired)."""
        c = self._cache
        if self.neighbour_skin <= 0 or c is None:
            return None
        idx = c["index"]
        if idx.shape[0] != state.n_alive or not state.alive[idx].all():
            return None
        x = state.x[idx]
        y = state.y[idx]
        work = c["work"]
        mass = state.mass[idx]
        changed = not ((mass == c["mass"]).all() and (state.floe_thickness[idx] == c["floe_thickness"]).all())
        self._steps_since_refresh += 1
        refresh = force_refresh or changed or self._steps_since_refresh >= self.derived_interval
        if refresh and idx.size:
            # between refreshes nothing reads the lists (free drift needs no neighbours), so
            # they are checked against the skin, and rebuilt, only when the density is due
            dx = x - c["x_built"]
            dy = y - c["y_built"]
            moved = skin_displacement(float(np.sqrt(np.max(dx * dx + dy * dy))), float(dx.min()), float(dx.max()),
                                      float(dy.min()), float(dy.max()))
            if moved >= 0.5 * self.neighbour_skin * c["l_min"]:
                return None
        work.x[:] = x
        work.y[:] = y
        if not refresh:
            c.update(x=x.copy(), y=y.copy())
            return work
        self._steps_since_refresh = 0
        work.mass[:] = mass
        density = self._kernels(work.n_real).mass_density_summation(
            work.x, work.y, work.mass, work.smoothing_length, work.n_real, work.offsets, work.neighbours, self.kind)
        self._derived(state, idx, work, density)
        c.update(x=x.copy(), y=y.copy(), mass=work.mass.copy(), floe_thickness=work.floe_thickness.copy())
        return work

    def _derived(self, state, idx, work, density):
        p = self.params
        mean_thickness = density / p.ice_density
        floe = np.maximum(state.floe_thickness[idx], mean_thickness)   # ridging rule: A <= 1
        concentration = np.minimum(1.0, mean_thickness / floe)
        work.mass_density[:work.n_real] = density
        work.floe_thickness[:] = floe
        work.concentration[:] = concentration
        work.strength[:] = p.ice_strength * mean_thickness * np.exp(
            -p.strength_concentration_exponent * (1.0 - concentration))
        state.mass_density[idx] = density
        state.mean_thickness[idx] = mean_thickness
        state.concentration[idx] = concentration
        state.floe_thickness[idx] = floe

    def _iterate_smoothing(self, state, idx, x, y, mass, l_lists, density, offsets, neighbours, l_min):
        """Skin lists (no ghosts) only: the lists were just built with the smoothing length
        l_old of the last refresh, which lags the positions by up to ``derived_interval``
        steps. ``SMOOTHING_PASSES`` fixed-point passes of seed eq. 10,
        l <- l0 clip((M0 / M(l))^(1/2)), each followed by M(l) on the same lists, bring the
        summation to the current density. The lists hold every pair within (s + skin) l_old,
        so l is capped at l_old (1 + skin / (2 s)), which leaves half the skin for motion:
        the skin trigger length l_min is halved. After 2 h of hourly refreshes, 99,856
        drifting particles: 1 pass leaves 1432 particles more than 1 % off the every-step
        density, 2 passes 72, 4 passes 24 (docs/bench/solver.md).
        Returns (l, M, l_min) for the workspace."""
        if not self.variable_smoothing:
            return l_lists, density, l_min
        low, high = self.smoothing_bounds
        cap = l_lists * (1.0 + 0.5 * self.neighbour_skin / self.support)
        l_new = l_lists
        again = density
        for _ in range(SMOOTHING_PASSES):
            with np.errstate(invalid="ignore", divide="ignore"):
                ratio = np.sqrt(state.reference_mass_density[idx] / again)
            l_next = np.minimum(state.reference_smoothing_length[idx] * np.clip(ratio, low, high), cap)
            if not np.isfinite(l_next).all():
                break
            l_new = l_next
            again = self._kernels(idx.size).mass_density_summation(x, y, mass, l_new, idx.size, offsets, neighbours,
                                                                   self.kind)
        return l_new, again, 0.5 * l_min

    def _prepare(self, state: ParticleState, gradients: bool = True, raster=None) -> Workspace:
        """Working arrays at the current positions (from the cache when still valid).
        gradients False: the large-set rebuild may leave the pair kernel gradients,
        correction matrices and mass-weighted gradients to the next call that asks for
        them at the same positions (the rebuild at the end of a step: when the state
        changes before the next step, as at a column step or a free-drift step, they
        are never needed). They are computed from the workspace's own arrays, so the
        same bits whenever they are computed. ``raster``: what ``_small_raster`` returned
        for this state, when the caller has it (else it is asked again)."""
        if self._cache_valid(state):
            work = self._cache["work"]
            if gradients and self._cache.get("deferred") is not None:
                self._pair_pass(work, self._cache.pop("deferred"))
            return work
        reused = self._reuse_with_skin(state)
        if reused is not None:
            return reused
        self._steps_since_refresh = 0
        p = self.params
        fused = self._rebuild_small(state, raster)
        if fused is not None:
            return fused
        idx = np.flatnonzero(state.alive)
        if idx.size:
            # cells of the search's small-l grid (solver.neighbours.build_neighbours): a few
            # particles with a large l do not coarsen the memory order of the rest
            sl_alive = state.smoothing_length[idx]
            lcell = float(search_cell_length(sl_alive))
            idx = idx[spatial_order(state.x[idx], state.y[idx], self.support * lcell)]
        n = idx.size
        fields = (state.x, state.y, state.smoothing_length, state.mass, state.floe_thickness, state.mass_density,
                  state.mean_thickness, state.concentration)
        compiled = all(a.dtype == np.float64 and a.ndim == 1 for a in fields)
        if compiled:
            x, y, sl, mass = gather_alive(idx, state.x, state.y, state.smoothing_length, state.mass)
        else:
            x = state.x[idx]
            y = state.y[idx]
            sl = state.smoothing_length[idx]
            mass = state.mass[idx]
        parent, gx, gy, reflection = self.boundaries.ghosts(x, y, self.support * sl)
        skin_factor = 1.0 + self.neighbour_skin / self.support
        if compiled:
            x_all, y_all, l_all, m_all, search = append_ghosts(x, y, sl, mass, parent, gx, gy, skin_factor)
        else:
            x_all = np.concatenate([x, gx])
            y_all = np.concatenate([y, gy])
            l_all = np.concatenate([sl, sl[parent]])
            m_all = np.concatenate([mass, mass[parent]])
            search = l_all * skin_factor
        kern = self._kernels(n)
        large = kern is PARALLEL
        if large:
            self._pool_turn ^= 1
            pool = self._pair_pools[self._pool_turn]
            offsets, buffer, n_pairs = build_neighbours_one_pass(x_all, y_all, search, n, self.kind,
                                                                 self._rows(n), pool.get("neighbours", _NO_NEIGHBOURS))
            pool["neighbours"] = buffer
            neighbours = buffer[:n_pairs]
        else:
            offsets, neighbours = kern.build_neighbours(x_all, y_all, search, n, self.kind)
        density = kern.mass_density_summation(x_all, y_all, m_all, l_all, n, offsets, neighbours, self.kind)
        l_min = float(sl.min()) if n else 0.0
        if self.neighbour_skin > 0 and n:
            l_all, density, l_min = self._iterate_smoothing(state, idx, x_all, y_all, m_all, l_all, density,
                                                           offsets, neighbours, l_min)
        if compiled:
            floe, mean_thickness, concentration, density_all = derived_fields(
                idx, density, parent, p.ice_density, state.floe_thickness, state.mass_density,
                state.mean_thickness, state.concentration)
        else:
            floe = state.floe_thickness[idx].copy()
            mean_thickness = density / p.ice_density
            floe = np.maximum(floe, mean_thickness)          # ridging rule: A <= 1
            concentration = np.minimum(1.0, mean_thickness / floe)
            state.mass_density[idx] = density
            state.mean_thickness[idx] = mean_thickness
            state.concentration[idx] = concentration
            state.floe_thickness[idx] = floe
            density_all = np.concatenate([density, density[parent]])
        strength = p.ice_strength * mean_thickness * np.exp(
            -p.strength_concentration_exponent * (1.0 - concentration))
        deferred = None
        if self.needs_stress and n and large:
            # the three pair kernels below in one pass, into kept buffers (the same bits),
            # now or at the first call that needs them (``_pair_pass``)
            dw_x = dw_y = mdw_x = mdw_y = np.zeros(0)
            corr = np.zeros((n, 4))
            deferred = pool
        elif self.needs_stress and n:
            dw_x, dw_y = kern.pair_kernel_gradients(x_all, y_all, l_all, n, offsets, neighbours, self.kind)
            if self.gradient_correction:
                corr = kern.gradient_correction(x_all, y_all, m_all, density_all, n, offsets, neighbours, dw_x, dw_y)
            else:
                corr = np.tile(np.array([1.0, 0.0, 0.0, 1.0]), (n, 1))
            mdw_x, mdw_y = kern.mass_weighted_gradients(m_all, n, offsets, neighbours, dw_x, dw_y)
        else:
            dw_x = dw_y = mdw_x = mdw_y = np.zeros(0)
            corr = np.zeros((n, 4))
        work = self._workspace(n, x_all, y_all, m_all, density_all, l_all, floe, concentration, strength,
                               offsets, neighbours, dw_x, dw_y, mdw_x, mdw_y, corr, parent, reflection)
        self._cache = {"index": idx, "x": x.copy(), "y": y.copy(), "mass": mass.copy(),
                       "floe_thickness": floe.copy(), "work": work, "x_built": x.copy(), "y_built": y.copy(),
                       "l_lists": sl.copy(), "l_min": l_min}
        if deferred is not None:
            if gradients:
                self._pair_pass(work, deferred)
            else:
                self._cache["deferred"] = deferred
        return work

    def _pair_pass(self, work: Workspace, pool: dict) -> None:
        """The pair kernel gradients, correction matrices (identity when off) and
        mass-weighted gradients of a large-set workspace in one pass
        (``sph.pair_gradients_fused``, the bits of the three separate kernels), into the
        pool's buffers."""
        n = work.n_real
        n_pairs = work.neighbours.shape[0]
        dw_x, dw_y, mdw_x, mdw_y = (_kept(pool, name, n_pairs) for name in ("dw_x", "dw_y", "mdw_x", "mdw_y"))
        corr = _kept(pool, "correction", 4 * n).reshape(n, 4)
        pair_gradients_fused(work.x, work.y, work.smoothing_length, work.mass, work.mass_density, n, work.offsets,
                             work.neighbours, self.kind, self.gradient_correction, dw_x, dw_y, mdw_x, mdw_y, corr)
        if not self.gradient_correction:
            corr[:] = (1.0, 0.0, 0.0, 1.0)
        work.dw_x, work.dw_y, work.mdw_x, work.mdw_y, work.correction = dw_x, dw_y, mdw_x, mdw_y, corr

    def _rows(self, n: int) -> np.ndarray:
        """Scratch of the one-pass neighbour search for n queries (kept; empty beyond
        ROW_SCRATCH_BYTES, which leaves the search to its two passes)."""
        size = n * ROW_CAP
        if size * 4 > ROW_SCRATCH_BYTES:
            return _NO_NEIGHBOURS
        if self._row_scratch.shape[0] < size:
            self._row_scratch = np.empty(size + size // 10, np.int32)
        return self._row_scratch

    def _workspace(self, n, x_all, y_all, m_all, density_all, l_all, floe, concentration, strength,
                   offsets, neighbours, dw_x, dw_y, mdw_x, mdw_y, corr, parent, reflection) -> Workspace:
        """A step's workspace over n real particles followed by their ghosts (the ``*_all``
        arrays), velocities, stresses and forcing zeroed, for both rebuild paths."""
        p = self.params
        n_all = x_all.shape[0]
        zeros = np.zeros(n)
        return Workspace(
            n_real=n, x=x_all, y=y_all, u=np.zeros(n_all), v=np.zeros(n_all),
            u_old=zeros.copy(), v_old=zeros.copy(), mass=m_all, mass_density=density_all,
            smoothing_length=l_all, floe_thickness=floe, concentration=concentration, strength=strength,
            s11=np.zeros(n_all), s22=np.zeros(n_all), s12=np.zeros(n_all),
            offsets=offsets, neighbours=neighbours, dw_x=dw_x, dw_y=dw_y, mdw_x=mdw_x, mdw_y=mdw_y, correction=corr,
            corrected=self.gradient_correction, bx=zeros.copy(), by=zeros.copy(),
            u_water=zeros.copy(), v_water=zeros.copy(), coriolis=zeros.copy(),
            ghost_parent=parent, ghost_reflection=reflection,
            water_coefficient=p.water_density * p.water_drag / p.ice_density,
            cos_turn=self._cos_turn, sin_turn=self._sin_turn)

    def _small_raster(self, state: ParticleState):
        """The coast raster arguments (``_NO_RASTER`` without coast) where the fused
        small-set passes of ``solver.small_sets`` apply: some alive particles, fewer than
        ``parallel_threshold`` (serial kernels), no walls, no Verlet skin, a boolean alive
        mask and float64 (n,) state arrays. None elsewhere (the general path)."""
        n_alive = state.n_alive
        if (n_alive == 0 or n_alive >= self.parallel_threshold or self.neighbour_skin > 0
                or self.boundaries.walls is not None or state.alive.dtype != np.bool_):
            return None
        for name in _SMALL_FIELDS:
            a = getattr(state, name)
            if a.dtype != np.float64 or a.ndim != 1:
                return None
        coast = self.boundaries.coast
        if coast is not None and coast.any_land:
            return coast.raster_args()
        return _NO_RASTER

    def _rebuild_small(self, state: ParticleState, raster=None) -> Workspace | None:
        """The workspace rebuild in one compiled call (``small_sets.rebuild_small``) for a
        small set (serial kernels) without walls or Verlet skin and with float64 state
        arrays; the same result to the bit as the general path below it. None where it
        does not apply. ``raster``: ``_small_raster(state)`` when the caller has it."""
        if raster is None:
            raster = self._small_raster(state)
        if raster is None:
            return None
        fields = (state.x, state.y, state.smoothing_length, state.mass, state.floe_thickness, state.mass_density,
                  state.mean_thickness, state.concentration)
        p = self.params
        (idx, parent, reflection, x_all, y_all, l_all, m_all, offsets, neighbours, density_all, floe,
         mean_thickness, concentration, dw_x, dw_y, mdw_x, mdw_y, corr, l_min) = rebuild_small(
            state.alive, *fields, float(self.support), self.kind, p.ice_density, raster is not _NO_RASTER,
            *raster, self.needs_stress, self.gradient_correction)
        n = idx.size
        # numpy's exp, as in the general path (numba's is not numpy's to the bit)
        strength = p.ice_strength * mean_thickness * np.exp(
            -p.strength_concentration_exponent * (1.0 - concentration))
        work = self._workspace(n, x_all, y_all, m_all, density_all, l_all, floe, concentration, strength,
                               offsets, neighbours, dw_x, dw_y, mdw_x, mdw_y, corr, parent, reflection)
        x = x_all[:n].copy()
        y = y_all[:n].copy()
        self._cache = {"index": idx, "x": x, "y": y, "mass": m_all[:n].copy(),
                       "floe_thickness": floe.copy(), "work": work, "x_built": x.copy(), "y_built": y.copy(),
                       "l_lists": l_all[:n].copy(), "l_min": float(l_min)}
        return work

    def refresh_derived(self, state: ParticleState) -> None:
        """Bring mass_density, mean_thickness, concentration, the ridged floe_thickness and
        the smoothing length up to date at the current positions. A no-op when
        ``derived_interval`` is 1 (they are current after every step). Call before
        reading them for output."""
        if self.derived_interval == 1:
            return
        self._check_state(state)
        work = self._reuse_with_skin(state, force_refresh=True)
        if work is None:
            self._cache = None
            work = self._prepare(state)
        self._update_smoothing_length(state, self._cache["index"], work.mass_density[:work.n_real])

    def checkpoint_arrays(self) -> dict[str, np.ndarray]:
        """What the next steps depend on besides the particle state, for checkpoints.

        Only free drift with a Verlet skin keeps such memory between steps: the refresh
        counter of ``derived_interval``, and the neighbour lists with the positions,
        smoothing lengths and density they were last built or refreshed with. Empty
        otherwise (every other configuration rebuilds its workspace from the state, so
        a restored state alone continues bit-identically). Pass the dict, with the
        restored state, to ``restore_arrays`` of a model built with the same arguments.
        """
        c = self._cache
        if self.neighbour_skin <= 0 or c is None or c["index"].size == 0:
            return {}
        work = c["work"]
        n = work.n_real
        return {"steps_since_refresh": np.array([self._steps_since_refresh], np.int64),
                "index": c["index"].copy(), "x": c["x"].copy(), "y": c["y"].copy(), "mass": c["mass"].copy(),
                "floe_thickness": c["floe_thickness"].copy(), "x_built": c["x_built"].copy(),
                "y_built": c["y_built"].copy(), "smoothing_length_lists": c["l_lists"].copy(),
                "smoothing_length": work.smoothing_length[:n].copy(), "mass_density": work.mass_density[:n].copy(),
                "l_min": np.array([c["l_min"]])}

    def restore_arrays(self, state: ParticleState, arrays: dict[str, np.ndarray]) -> None:
        """Continue from a checkpoint: ``state`` is the restored particle state, ``arrays``
        what ``checkpoint_arrays`` returned. The lists are rebuilt from the positions and
        smoothing lengths they were built with, so that they, the cell order and the
        refresh schedule are those of the uninterrupted run (bit-identical continuation).
        An empty dict (or lists that no longer match the alive particles) leaves the
        model to rebuild from the state at the next step, as the uninterrupted run would.
        Raises StateError naming a missing or malformed array."""
        self._cache = None
        self._steps_since_refresh = 0
        if not arrays:
            return
        names = ("steps_since_refresh", "l_min", "index", "x", "y", "mass", "floe_thickness", "x_built", "y_built",
                 "smoothing_length_lists", "smoothing_length", "mass_density")
        missing = [name for name in names if name not in arrays]
        if missing:
            raise StateError(f"dynamics checkpoint lacks {', '.join(missing)}")
        idx = np.asarray(arrays["index"], np.int64)
        n = idx.size
        bad = [name for name in names[3:] if np.shape(arrays[name]) != (n,)]
        bad += [name for name in names[:2] if np.shape(arrays[name]) != (1,)]
        if bad or (n and not 0 <= idx.min() <= idx.max() < state.n):
            raise StateError(f"dynamics checkpoint arrays {bad or ['index']} do not match its {n} listed "
                             f"particles of {state.n}")
        if self.neighbour_skin <= 0 or n != state.n_alive or not state.alive[idx].all():
            return
        built = state.copy()
        built.x[idx] = arrays["x_built"]
        built.y[idx] = arrays["y_built"]
        built.smoothing_length[idx] = arrays["smoothing_length_lists"]
        built.mass[idx] = arrays["mass"]
        built.floe_thickness[idx] = arrays["floe_thickness"]
        work = self._prepare(built)
        c = self._cache
        if not np.array_equal(c["index"], idx):
            self._cache = None
            return
        # the workspace as the last step left it: positions, and the smoothing length, density
        # and (ridged) floe thickness of the last refresh; concentration and strength are
        # unused by free drift
        c.update(x=np.array(arrays["x"], np.float64), y=np.array(arrays["y"], np.float64),
                 mass=np.array(arrays["mass"], np.float64),
                 floe_thickness=np.array(arrays["floe_thickness"], np.float64))
        work.x[:n] = c["x"]
        work.y[:n] = c["y"]
        work.mass_density[:n] = arrays["mass_density"]
        work.smoothing_length[:n] = arrays["smoothing_length"]
        work.floe_thickness[:] = c["floe_thickness"]
        c["l_min"] = float(arrays["l_min"][0])
        self._steps_since_refresh = int(arrays["steps_since_refresh"][0])

    def strain_rates(self, state: ParticleState) -> tuple[np.ndarray, np.ndarray]:
        """Divergence e11 + e22 and maximum shear sqrt((e11 - e22)^2 + 4 e12^2) (1/s)
        from seed eq. 15 at the current positions, one value per particle (NaN where
        retired). For products and figures (linear kinematic features)."""
        from .sph import velocity_gradients

        self.needs_stress, needs = True, self.needs_stress
        try:
            self._cache = None
            work = self._prepare(state)
            idx = self._cache["index"]
            n = work.n_real
            work.u[:n] = state.u[idx]
            work.v[:n] = state.v[idx]
            parent, refl = work.ghost_parent, work.ghost_reflection
            work.u[n:] = refl[:, 0] * work.u[parent] + refl[:, 1] * work.v[parent]
            work.v[n:] = refl[:, 1] * work.u[parent] + refl[:, 2] * work.v[parent]
            g = velocity_gradients(work.u, work.v, work.mass, work.mass_density, n, work.offsets,
                                   work.neighbours, work.dw_x, work.dw_y, work.correction, work.corrected)
        finally:
            self.needs_stress = needs
            self._cache = None
        divergence = np.full(state.n, np.nan)
        shear = np.full(state.n, np.nan)
        divergence[idx] = g[:, 0] + g[:, 3]
        shear[idx] = np.sqrt((g[:, 0] - g[:, 3]) ** 2 + (g[:, 1] + g[:, 2]) ** 2)
        return divergence, shear

    # ------------------------------------------------------------------ step
    def _load_forcing(self, work: Workspace, state, forcing: DynamicsForcing, idx, dt):
        """Forcing of the particles ``idx`` into the workspace: b = tilt + tau_a / M (tilt
        from the currents, dU_w/dt + f k x U_w, or -g grad(ssh), or none), f = 2 Omega
        sin(lat), and the current at the end of the step U_w + (dt/2) dU_w/dt. The six
        forcing arrays are gathered and checked in one compiled pass."""
        p = self.params
        arrays = self._forcing_arrays(state, forcing)
        gathered = np.empty((len(FORCING_FIELDS), idx.size))   # gathered once, checked, then used
        bad = gather_finite(idx, arrays, gathered)
        if bad >= 0:
            raise StateError(f"DynamicsForcing.{FORCING_FIELDS[bad]} has non-finite values at alive particles")
        u_air, v_air, u_water, v_water, dudt, dvdt = gathered
        coriolis = 2.0 * p.earth_rotation * np.sin(np.radians(state.lat[idx]))
        tilt_x = np.zeros(idx.size)
        tilt_y = np.zeros(idx.size)
        if p.tilt == "ssh":
            if forcing.ssh_grad_x is None or forcing.ssh_grad_y is None:
                raise StateError("tilt 'ssh' needs DynamicsForcing.ssh_grad_x and ssh_grad_y")
            tilt_x = -p.gravity * np.asarray(forcing.ssh_grad_x, np.float64)[idx]
            tilt_y = -p.gravity * np.asarray(forcing.ssh_grad_y, np.float64)[idx]
            if not (np.isfinite(tilt_x).all() and np.isfinite(tilt_y).all()):
                raise StateError("DynamicsForcing.ssh_grad_x/ssh_grad_y have non-finite values")
        # the implicit drag acts on V^{n+1}: pair it with the current at the end of the step
        forcing_terms(u_water, v_water, dudt, dvdt, coriolis, p.tilt == "from-currents", float(dt), tilt_x, tilt_y,
                      work.u_water, work.v_water)
        bx, by = self._kernels(idx.size).explicit_acceleration(
            u_air, v_air, tilt_x, tilt_y, work.floe_thickness, p.air_density * p.air_drag / p.ice_density, idx.size)
        work.bx[:] = bx
        work.by[:] = by
        work.coriolis[:] = coriolis

    def step(self, state: ParticleState, forcing: DynamicsForcing, dt: float,
             block: np.ndarray | None = None) -> StepDiagnostics:
        """Advance ``state`` in place by dt seconds; returns the step's diagnostics.

        ``forcing`` is sampled at the middle of the step, t + dt/2, which makes the
        tilt, Coriolis and drag terms centred (second order). The implicit water drag
        acts on V^{n+1}, so it uses the current at the end of the step,
        U_w + (dt/2) dU_w/dt. Forcing sampled at the start of the step still works,
        at first order. ``block``: optionally the six FORCING_FIELDS arrays of
        ``forcing`` as the rows of one C-contiguous float64 (6, n) array (the rows are
        ``forcing``'s arrays: the caller built ``forcing`` from them), read instead of
        gathering them one by one; one of another shape or type is ignored. Raises
        UnstableError if the velocity becomes non-finite, StateError for inconsistent
        arrays and ValueError for a bad dt.
        """
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        self._block = block
        threads = numba.get_num_threads()
        serial = threads > 1 and state.n_alive < self.parallel_threshold
        if serial:
            numba.set_num_threads(1)
        try:
            return self._step(state, forcing, float(dt))
        finally:
            self._block = None
            if serial:
                numba.set_num_threads(threads)

    def _step(self, state, forcing, dt: float) -> StepDiagnostics:
        fused = fused_free_drift_step(self, state, forcing, dt)
        if fused is not None:
            return fused
        self._check_state(state)
        diag = StepDiagnostics()
        fill_totals(diag, state, dt)      # its CFL number max |V^n| dt / l decides the substeps
        cfl = diag.cfl
        substeps = max(1, math.ceil(cfl / self.max_cfl))
        if substeps > 1:
            diag.warnings.append(f"step of {dt:g} s split into {substeps} substeps: particles would "
                                 f"move {cfl:.2f} smoothing lengths (limit {self.max_cfl:g})")
        sub_dt = dt / substeps
        for _ in range(substeps):
            self._substep(state, forcing, sub_dt, diag)
        diag.substeps = substeps
        fill_totals(diag, state, sub_dt)
        return diag

    def _forcing_arrays(self, state, forcing: DynamicsForcing):
        """The six forcing arrays (FORCING_FIELDS) as contiguous float64, each checked to
        have the state's shape (n,): the step's ``block`` when it is a C-contiguous float64
        (6, n) array (its rows are those arrays), else a tuple of them."""
        n = state.n
        block = self._block
        if (block is not None and isinstance(block, np.ndarray) and block.shape == (len(FORCING_FIELDS), n)
                and block.dtype == np.float64 and block.flags.c_contiguous):
            return block
        arrays = []
        for name in FORCING_FIELDS:
            arr = getattr(forcing, name)
            if arr is None or np.shape(arr) != (n,):
                raise StateError(f"DynamicsForcing.{name} must have shape ({n},), got "
                                 f"{None if arr is None else np.shape(arr)}")
            arrays.append(np.ascontiguousarray(arr, np.float64))
        return tuple(arrays)

    def _solve(self, work, dt, diag: StepDiagnostics):
        history = np.zeros(max(int(getattr(self.rheology, "max_iterations", 1)),
                               int(getattr(self.rheology, "evp_subcycles", 1)), 1))
        if self.needs_stress:
            stats: dict = {}
            iterations, residual, warnings = self.rheology.solve(work, dt, self.params, history, stats)
            diag.mevp_active += int(stats.get("active", 0))
            diag.mevp_inactive += int(stats.get("inactive", 0))
            first = int(stats.get("fallback_iterations", 0) or 0)
            if first:
                diag.mevp_fallbacks += 1
                diag.mevp_fallback_iterations += first
        else:
            iterations, residual, warnings = self.rheology.solve(work, dt, self.params, history)
        self.last_residual_history = history[:iterations].copy()
        diag.iterations += iterations
        diag.residual = residual
        diag.warnings.extend(warnings)

    def _substep_small(self, state, forcing, dt, diag: StepDiagnostics, work, idx, raster):
        """``_substep`` for small sets without walls (``_small_raster``): the forcing and the
        start of the substep, and its end after the rheology, each in one compiled call
        (``small_sets.begin_substep_small``, ``finish_substep_small``); the same kernels in
        the same order as the general path, so the same result to the bit
        (tests/solver/test_fused_rebuild.py)."""
        p = self.params
        n = work.n_real
        arrays = self._forcing_arrays(state, forcing)
        coriolis = 2.0 * p.earth_rotation * np.sin(np.radians(state.lat[idx]))   # numpy's sin, as elsewhere
        bad = begin_substep_small(
            idx, arrays, coriolis, p.tilt == "from-currents", float(dt), p.air_density * p.air_drag / p.ice_density,
            state.u, state.v, state.s11, state.s22, state.s12, work.ghost_parent, work.ghost_reflection,
            work.floe_thickness, work.u, work.v, work.u_old, work.v_old, work.s11, work.s22, work.s12,
            work.u_water, work.v_water, work.bx, work.by, work.coriolis)
        if bad >= 0:
            raise StateError(f"DynamicsForcing.{FORCING_FIELDS[bad]} has non-finite values at alive particles")
        self._solve(work, dt, diag)
        open_box = self.boundaries.open_boundary
        finite, limited, leaving = finish_substep_small(
            n, work.x, work.y, work.u, work.v, work.smoothing_length, work.s11, work.s22, work.s12, float(dt),
            self.boundaries.margin_fraction, raster is not _NO_RASTER, *raster, PUSH_PASSES, open_box is not None,
            *(open_box or (0.0, 0.0, 0.0, 0.0)), idx, state.x, state.y, state.u, state.v, state.s11, state.s22,
            state.s12)
        diag.limited_count += int(limited)
        if not finite:
            raise UnstableError(f"non-finite ice velocity after a {dt:g} s step with rheology "
                                f"{self.rheology.name!r}; reduce dt or use method 'mevp'")
        # the raster still applies to the state unless particles are retired here
        self._end_substep(state, diag, work, idx, leaving, raster)

    def _end_substep(self, state, diag: StepDiagnostics, work, idx, leaving, raster=None) -> None:
        """After a substep's positions are in the state: retire the particles ``idx[leaving]``
        (past the open boundary), rebuild the workspace at the new positions and update
        the smoothing lengths from its density (seed eq. 10). ``raster``: the substep's
        ``_small_raster``, reused when no particle is retired."""
        diag.neighbour_count = float(work.neighbours.shape[0] / work.n_real)
        if np.count_nonzero(leaving):
            raster = None
            gone = idx[leaving]
            state.alive[gone] = False
            diag.retired_count += int(gone.size)
            diag.retired_mass += float(state.mass[gone].sum())
        new_work = self._prepare(state, gradients=False, raster=raster)   # the density now, gradients when used
        self._update_smoothing_length(state, self._cache["index"], new_work.mass_density[:new_work.n_real])

    def _substep(self, state, forcing, dt, diag: StepDiagnostics):
        raster = self._small_raster(state)     # None without alive particles
        work = self._prepare(state, raster=raster)
        idx = self._cache["index"]
        n = work.n_real
        if n == 0:
            return
        if raster is not None and self.params.tilt != "ssh":
            self._substep_small(state, forcing, dt, diag, work, idx, raster)
            return
        self._load_forcing(work, state, forcing, idx, dt)
        moving = (state.x, state.y, state.u, state.v, state.s11, state.s22, state.s12)
        compiled = all(a.dtype == np.float64 and a.ndim == 1 for a in moving)
        if compiled:
            load_velocity_stress(idx, state.u, state.v, state.s11, state.s22, state.s12, work.ghost_parent,
                                 work.ghost_reflection, work.u, work.v, work.u_old, work.v_old, work.s11, work.s22,
                                 work.s12)
        else:
            u0 = state.u[idx]
            v0 = state.v[idx]
            work.u[:n] = u0
            work.v[:n] = v0
            work.u_old[:] = u0
            work.v_old[:] = v0
            parent = work.ghost_parent
            refl = work.ghost_reflection
            work.u[n:] = refl[:, 0] * u0[parent] + refl[:, 1] * v0[parent]
            work.v[n:] = refl[:, 1] * u0[parent] + refl[:, 2] * v0[parent]
            work.s11[:n] = state.s11[idx]
            work.s22[:n] = state.s22[idx]
            work.s12[:n] = state.s12[idx]
        self._solve(work, dt, diag)
        u = work.u[:n].copy()
        v = work.v[:n].copy()
        x = work.x[:n].copy()
        y = work.y[:n].copy()
        sl = work.smoothing_length[:n]
        diag.limited_count += self.boundaries.limit_velocity(x, y, u, v, sl, dt)
        if not advance_positions(x, y, u, v, float(dt)):      # x += dt u, y += dt v
            raise UnstableError(f"non-finite ice velocity after a {dt:g} s step with rheology "
                                f"{self.rheology.name!r}; reduce dt or use method 'mevp'")
        self.boundaries.enforce_positions(x, y, sl)
        if compiled:
            scatter_step(idx, x, y, u, v, work.s11, work.s22, work.s12, *moving)
        else:
            state.x[idx] = x
            state.y[idx] = y
            state.u[idx] = u
            state.v[idx] = v
            state.s11[idx] = work.s11[:n]
            state.s22[idx] = work.s22[:n]
            state.s12[idx] = work.s12[:n]
        self._end_substep(state, diag, work, idx, self.boundaries.outside_open_boundary(x, y))
