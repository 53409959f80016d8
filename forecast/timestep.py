"""Adaptive dynamics step and coarsened thermodynamics (issue 7 section 3).

Both decisions are made around the solver (never inside its kernels), are automatic,
and are recorded in run.json (``bookkeeping.skips``: ``adaptive_time_step`` and
``thermodynamics_coarsening``) with their reason, bounds and counts. Their speed gained
and error added are measured in docs/bench/adaptive-steps.md.

**Adaptive dynamics step** (:class:`AdaptiveSteps`). The scene's ``numerics.dt_dynamics``
stays the base step dt_0; output times, checkpoints and thermodynamic steps stay whole
multiples of it. Each dynamics step is k dt_0 with the integer

    k = min(K_cap, K_room, 2 k_prev, k_ceiling, k_cfl, k_forcing, k_response, k_deformation)

- K_cap = ``numerics.dt_max_factor`` (default 10; at most 3600 s / dt_0; 1: the adaptation is off);
- K_room: base steps to the next output, checkpoint, thermodynamic step or the end
  (a step never crosses one); 2 k_prev: the step at most doubles from one step to the next;
- CFL (a): with the largest particle speed s = max(|u|, |u_fd|) (m/s, the ice's own
  speed and its free-drift speed below) and the smoothing length l (m),

      k_cfl = floor(c_cfl min(l / s) / dt_0),    c_cfl = ``numerics.dt_cfl`` (default 0.25)

  half the solver's own limit (``DynamicsModel.max_cfl`` = 0.5, above which it splits a
  step into substeps, which would make the long step pointless);
- forcing time scale (b): the free-drift velocity u_fd = U_w + alpha W (free drift
  without Coriolis, Leppaeranta 2011, The Drift of Sea Ice, 2nd ed.; alpha = sqrt(rho_a
  C_a / (rho_w C_w)), the Nansen number, about 0.017 with the default drags) is the
  velocity the forcing asks of the ice. Its change over the stretch T to the next
  boundary (output, thermodynamic step or end; at most 600 s) is sampled
  from the readers at both ends once per stretch, for every step starting in it
  (``_forcing_bounds``), and the water's exact time
  rate (``Environment.water_velocity``: tidal harmonics, ocean slices) at its start:

      r = max_particles max(|u_fd(t+T) - u_fd(t)| / T, |dU_w/dt(t)|) / max(|u_fd(t)|, S)     (1/s)
      S = max(rms_particles |u_fd(t)|, U_FLOOR)
      k_forcing = floor(eps_F / (r dt_0)),    eps_F = ``numerics.dt_forcing_change`` (default 0.04)

  i.e. the forcing's velocity changes by at most eps_F of itself, or of the scene's rms
  free-drift speed S where it is locally weaker (at slack water: an absolute velocity
  error costs the same displacement there as anywhere, and the error measures are over
  the scene, so a local slack point must not hold the whole scene at dt_0);
- drag response time (c): the e-folding time of the ice's velocity under the quadratic
  water drag, tau = rho_i h / (rho_w C_w |u - U_w|) (s; h the floe thickness),

      k_response = floor(c_tau min(tau) / dt_0),    c_tau = ``numerics.dt_response`` (0: not applied)

- the ice's own rate of change (e): from the last dynamics step (of k' dt_0 seconds), per
  particle, the relative change of concentration A and floe thickness h (convergence
  and ridging, where the step's truncation error of the thickness field is made),

      d = max_particles max(|dA| / max(A, A_FLOOR), |dh| / max(h, H_FLOOR)) / (k' dt_0)     (1/s)
      k_deformation = floor(eps_D / (d dt_0)),    eps_D = ``numerics.dt_deformation_change`` (default 0.001)

  (1 for the first step, which has no rate yet);

- mEVP convergence (d): a step that the splitter of forecast.skips had to redo as 2^j
  substeps sets k_ceiling = max(1, k / 2^j); the ceiling doubles again after every step
  that converges.

With k = 1 the run is the fixed-step run; the decision costs two forcing samples per
dynamics step (positions, wind and water at t and t + T), taken only when the bounds
that need no forcing (cap, room, growth, mEVP, deformation) allow k > 1.

**Thermodynamics coarsening** (:class:`ThermoCoarsening`). At each thermodynamic time
(every ``numerics.dt_thermodynamics`` = dt_T) the column step is deferred when the last
column step shows that the skipped interval changes the ice negligibly; the next step
then integrates all the pending time in one step (dt = pending time), so the mass and
energy of the skipped interval are accounted for, not dropped. From the last column step
of length dt_last, per particle, the thickness rate and the surface-temperature rate are

    g = |h_after - h_before| / (dt_last max(h_before, H_FLOOR))       (1/s)
    q = |T_s,after - T_s,before| / dt_last                            (K/s)

and a step is deferred when, over the pending time P after deferring (P = m dt_T),

    max(g) P <= eps_h  and  max(q) P <= eps_T  and  m <= M,

eps_h = ``numerics.thermo_thickness_change`` (default 0.002), eps_T =
``numerics.thermo_temperature_change_k`` (default 0.5 K), M =
``numerics.thermo_max_coarsening`` (default 1: never deferred; docs/bench/adaptive-steps.md
measures no speed gained on the seed case). A column step always runs at an
output time (products carry the thermodynamics up to their time) and at the end of the
run, and the first column step always runs (no rates yet).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

#: m/s, the scene's rms free-drift speed below which relative forcing changes are taken
#: against this floor: a drift of 2 cm/s moves the ice 72 m in an hour, far below the 1-2 km particle
#: spacing, so relative changes of such slow forcing bound nothing that matters
U_FLOOR = 0.02
#: m, thickness below which the relative growth rate is taken against this floor (new ice
#: of 1 cm; thinner floes are retired by the column model as melted out)
H_FLOOR = 0.01
#: m/s, the relative ice-water speed below which the drag response time is taken against
#: this floor (otherwise tau -> infinity only loosens the bound: the floor keeps it finite)
DRAG_SPEED_FLOOR = 1e-3

#: s, the longest stretch over which one forcing evaluation serves every step starting in
#: it (AdaptiveSteps._forcing_bounds): over 600 s an M2 rate changes by at most 8 %
STRETCH_MAX_S = 600.0

ADAPTIVE = "adaptive_time_step"
THERMO = "thermodynamics_coarsening"
#: concentration below which the relative concentration change is taken against this floor
#: (ice this sparse is gridded below the 0.15 ice edge and carries no strength)
A_FLOOR = 0.05
LIMITS = ("cap", "room", "growth", "mevp", "cfl", "forcing", "response", "deformation")


class AdaptiveSteps:
    """Chooses the number k of base steps in the next dynamics step (module docstring).

    Its counts and state live in ``book.skips[ADAPTIVE]`` (checkpoints carry them)."""

    def __init__(self, max_factor: int, cfl: float, forcing_change: float, response: float, base_dt: float,
                 deformation_change: float = 0.001):
        if (max_factor < 1 or not cfl > 0 or not forcing_change > 0 or response < 0 or not base_dt > 0
                or not deformation_change > 0):
            raise ValueError("adaptive step needs max_factor >= 1, cfl > 0, forcing_change > 0, response >= 0, "
                             f"dt > 0, deformation_change > 0 (got {max_factor}, {cfl}, {forcing_change}, "
                             f"{response}, {base_dt}, {deformation_change})")
        self.deformation_change = float(deformation_change)
        self.max_factor = int(max_factor)
        self.cfl = float(cfl)
        self.forcing_change = float(forcing_change)
        self.response = float(response)
        self.base_dt = float(base_dt)

    def describe(self) -> dict:
        return {"max_factor": self.max_factor, "cfl": self.cfl, "forcing_change": self.forcing_change,
                "response": self.response, "deformation_change": self.deformation_change,
                "base_dt_s": self.base_dt, "deformation_rate_per_s": -1.0, "largest_deformation_rate_per_s": 0.0,
                "steps": 0, "base_steps": 0, "largest_factor": 1, "factor_counts": {},
                "limited_by": {name: 0 for name in LIMITS}, "last_factor": 1, "ceiling": self.max_factor,
                "forcing_evaluations": 0, "forcing_evaluation": None}

    @staticmethod
    def record(book) -> dict:
        return book.skips[ADAPTIVE]

    def choose(self, model, iteration: int, room: int) -> int:
        """k for the step from base iteration ``iteration``; ``room`` base steps are left
        before the next output, thermodynamic step or the end."""
        rec = self.record(model.book)
        bounds = {"cap": self.max_factor, "room": max(1, int(room)), "growth": 2 * int(rec["last_factor"]),
                  "mevp": int(rec["ceiling"])}
        deformation = float(rec["deformation_rate_per_s"])
        # before the first step there is no rate: that step is dt_0 (the spin-up from the
        # initial velocities is when the ice changes fastest)
        bounds["deformation"] = 1 if deformation < 0 else _floor_steps(self.deformation_change,
                                                                        deformation * self.base_dt)
        window = min(bounds.values())
        if window > 1:   # the bounds that sample the forcing only when the cheap ones leave room
            bounds.update(self._forcing_bounds(model, iteration, window, bounds["room"]))
        k = max(1, min(bounds.values()))
        limit = min(bounds, key=lambda name: (bounds[name], LIMITS.index(name)))
        rec["limited_by"][limit] += 1
        return int(k)

    def _forcing_bounds(self, model, iteration: int, window: int, room: int) -> dict:
        """k_cfl, k_forcing (and k_response) for a step from base iteration ``iteration``.

        Without the drag-response bound the forcing is sampled once per stretch: to the next
        boundary (outputs, thermodynamic steps: ``room`` base steps) but at most
        ``STRETCH_MAX_S`` long (never shorter than the candidate window), over the whole
        stretch, and its k_forcing and free-drift CFL
        rate serve every step that starts inside it (kept in the record, so a resumed run
        decides alike). Over a stretch of at most 600 s (both samples) a tidal rate changes
        by at most omega T = 8 % (M2), and a reader's linear interpolation between hourly
        slices has one rate per slice, which the chord over the stretch includes. The ice's
        own CFL rate max |u| / l is taken at every step."""
        if self.response > 0:
            out = self._physical_bounds(model, iteration, window)
            out.pop("drift_cfl_rate_per_s", None)
            return out
        rec = self.record(model.book)
        kept = rec.get("forcing_evaluation")
        if kept is None or not kept["from"] <= iteration < kept["until"]:
            span = max(window, min(int(room), int(STRETCH_MAX_S // self.base_dt)))
            out = self._physical_bounds(model, iteration, span)
            if not out:
                return {}
            kept = {"from": int(iteration), "until": int(iteration + span), "forcing": int(out["forcing"]),
                    "drift_cfl_rate_per_s": float(out["drift_cfl_rate_per_s"])}
            rec["forcing_evaluation"] = kept
            rec["forcing_evaluations"] = int(rec.get("forcing_evaluations", 0)) + 1
        st = model.state
        alive = st.alive
        if not alive.any():
            return {}
        if (alive.dtype == np.bool_ and st.u.dtype == np.float64 and st.v.dtype == np.float64
                and st.smoothing_length.dtype == np.float64):
            ice_rate = float(_largest_speed_rate(alive, st.u, st.v, st.smoothing_length))
        else:
            ice_rate = float(np.max(np.hypot(st.u[alive], st.v[alive]) / st.smoothing_length[alive]))
        rate = max(ice_rate, float(kept["drift_cfl_rate_per_s"]))
        return {"forcing": int(kept["forcing"]), "cfl": _floor_steps(self.cfl, rate * self.base_dt)}

    def _physical_bounds(self, model, iteration: int, window: int) -> dict:
        """k_cfl, k_forcing and k_response over a candidate window of ``window`` base steps
        (and the free-drift part of the CFL rate, max |u_fd| / l, 1/s)."""
        st = model.state
        alive = st.alive
        if not alive.any():
            return {}
        params = model.dynamics.params
        alpha = math.sqrt(params.air_density * params.air_drag / (params.water_density * params.water_drag))
        lon, lat = model.positions()
        lon, lat = lon[alive], lat[alive]
        t0 = iteration * self.base_dt
        span = window * self.base_dt
        fd0, water0, rate0 = self._free_drift(model, model.time_at(t0), lon, lat, alpha)
        fd1, _, _ = self._free_drift(model, model.time_at(t0 + span), lon, lat, alpha)
        change = np.hypot(fd1[0] - fd0[0], fd1[1] - fd0[1]) / span
        rate = np.maximum(change, np.hypot(rate0[0], rate0[1]))
        speed_fd = np.hypot(fd0[0], fd0[1])
        scale = max(float(np.sqrt(np.mean(speed_fd ** 2))), U_FLOOR)
        relative = float(np.max(rate / np.maximum(speed_fd, scale)))
        out = {"forcing": _floor_steps(self.forcing_change, relative * self.base_dt)}
        speed = np.maximum(np.hypot(st.u[alive], st.v[alive]), speed_fd)
        out["cfl"] = _floor_steps(self.cfl, float(np.max(speed / st.smoothing_length[alive])) * self.base_dt)
        out["drift_cfl_rate_per_s"] = float(np.max(speed_fd / st.smoothing_length[alive]))
        if self.response > 0:
            # velocities compare in the east/north frame: the ice's (x, y) rotated back
            angle = model.rotation(lon, lat)
            c, s = np.cos(angle), np.sin(angle)
            u_e = c * st.u[alive] + s * st.v[alive]
            v_n = -s * st.u[alive] + c * st.v[alive]
            relative_speed = np.maximum(np.hypot(u_e - water0[0], v_n - water0[1]), DRAG_SPEED_FLOOR)
            inverse_tau = params.water_density * params.water_drag * relative_speed / (
                params.ice_density * np.maximum(st.floe_thickness[alive], H_FLOOR))
            out["response"] = _floor_steps(self.response, float(np.max(inverse_tau)) * self.base_dt)
        return out

    @staticmethod
    def _free_drift(model, when, lon, lat, alpha):
        """u_fd = U_w + alpha W (east, north; m/s), U_w and dU_w/dt at ``when``."""
        env = model.environment
        sampler = getattr(env, "wind_and_water", None)
        fused = sampler(when, lon, lat) if sampler is not None else None   # one compiled pass where it applies
        if fused is not None:
            wind = {"eastward_wind": fused[0], "northward_wind": fused[1]}
            u_w, v_w, dudt, dvdt = fused[2], fused[3], fused[4], fused[5]
        else:
            wind = env.sample(("eastward_wind", "northward_wind"), when, lon, lat)
            u_w, v_w, dudt, dvdt = env.water_velocity(when, lon, lat)
        fd = (u_w + alpha * np.asarray(wind["eastward_wind"], float),
              v_w + alpha * np.asarray(wind["northward_wind"], float))
        return fd, (u_w, v_w), (dudt, dvdt)

    def after(self, book, k: int, split: int, before=None, after=None) -> None:
        """Count a step of k base steps; ``split``: the substeps the mEVP splitter used (1: none);
        ``before``, ``after``: (concentration, floe thickness) of the particles alive before
        the step, before and after it (for k_deformation)."""
        largest = None
        if before is not None and after is not None and before[0].size:
            change = np.maximum(np.abs(after[0] - before[0]) / np.maximum(before[0], A_FLOOR),
                                np.abs(after[1] - before[1]) / np.maximum(before[1], H_FLOOR))
            change = change[np.isfinite(change)]
            largest = float(np.max(change)) if change.size else -1.0
        self._count(book, k, split, largest)

    def after_masked(self, book, k: int, split: int, alive, concentration_before, thickness_before,
                     concentration, thickness) -> None:
        """:meth:`after` with the particles alive before the step given by the mask
        ``alive`` over whole (n,) float64 arrays (before the step: copies; after: the
        state's), in one compiled pass; the same rate to the last bit (the largest of
        the same finite elementwise changes)."""
        largest = None
        if alive.any():
            largest = float(_largest_change(alive, concentration_before, thickness_before, concentration,
                                            thickness, A_FLOOR, H_FLOOR))
        self._count(book, k, split, largest)

    def _count(self, book, k: int, split: int, largest) -> None:
        """``largest``: the largest finite relative change over the step (-1.0: none was
        finite; None: no particle, the rate is kept)."""
        rec = self.record(book)
        if largest is not None:
            rate = largest / (k * self.base_dt) if largest >= 0.0 else 0.0
            rec["deformation_rate_per_s"] = rate
            rec["largest_deformation_rate_per_s"] = max(float(rec["largest_deformation_rate_per_s"]), rate)
        rec["steps"] += 1
        rec["base_steps"] += int(k)
        rec["largest_factor"] = max(int(rec["largest_factor"]), int(k))
        counts = rec["factor_counts"]
        counts[str(k)] = counts.get(str(k), 0) + 1
        rec["last_factor"] = int(k)
        if split > 1:
            rec["ceiling"] = max(1, int(k) // int(split))
        else:
            rec["ceiling"] = min(self.max_factor, 2 * int(rec["ceiling"]))


@njit(cache=True)
def _largest_speed_rate(alive, u, v, smoothing_length):
    """np.max(np.hypot(u, v) / l) over the alive particles (at least one), NaN when any is NaN."""
    largest = -np.inf
    for i in range(alive.shape[0]):
        if alive[i]:
            r = math.hypot(u[i], v[i]) / smoothing_length[i]
            if r != r:
                return r
            if r > largest:
                largest = r
    return largest


@njit(cache=True)
def _largest_change(alive, a0, h0, a1, h1, a_floor, h_floor):
    """max over alive particles of the finite values of
    max(|a1 - a0| / max(a0, a_floor), |h1 - h0| / max(h0, h_floor)), each operation as
    numpy's (np.maximum gives NaN where either side is NaN); -1.0 when none is finite."""
    largest = -1.0
    for i in range(alive.shape[0]):
        if not alive[i]:
            continue
        da = a0[i] if (a0[i] > a_floor or a0[i] != a0[i]) else a_floor
        dh = h0[i] if (h0[i] > h_floor or h0[i] != h0[i]) else h_floor
        p = abs(a1[i] - a0[i]) / da
        q = abs(h1[i] - h0[i]) / dh
        if p != p or q != q:
            continue
        c = p if p > q else q
        if math.isfinite(c) and c > largest:
            largest = c
    return largest


def starts_at_multiple(iteration: int, steps: int, every: int) -> bool:
    """True when one of the base iterations ``iteration`` .. ``iteration + steps - 1`` (those a
    step of ``steps`` base steps starts from) is a multiple of ``every``: a periodic action
    due at the start of a base step falls in this step (with steps = 1: iteration % every == 0)."""
    return (iteration + steps - 1) // every != (iteration - 1) // every


def _floor_steps(budget: float, per_step: float) -> int:
    """The most whole base steps n with n * per_step <= budget (a large number when per_step is 0)."""
    if not per_step > 0 or not math.isfinite(per_step):
        return 1 << 30
    return max(1, int(math.floor(budget / per_step)))


class ThermoCoarsening:
    """Decides at each thermodynamic time whether the column step runs or is deferred
    (module docstring); counts and state in ``book.skips[THERMO]``."""

    def __init__(self, max_factor: int, thickness_change: float, temperature_change: float, dt_thermo: float):
        if max_factor < 1 or not thickness_change > 0 or not temperature_change > 0 or not dt_thermo > 0:
            raise ValueError("thermodynamics coarsening needs max_factor >= 1 and positive bounds "
                             f"(got {max_factor}, {thickness_change}, {temperature_change}, {dt_thermo})")
        self.max_factor = int(max_factor)
        self.thickness_change = float(thickness_change)
        self.temperature_change = float(temperature_change)
        self.dt_thermo = float(dt_thermo)

    def describe(self) -> dict:
        return {"max_factor": self.max_factor, "thickness_change": self.thickness_change,
                "temperature_change_k": self.temperature_change, "dt_thermodynamics_s": self.dt_thermo,
                "column_steps": 0, "deferred": 0, "longest_step_s": 0.0, "pending_s": 0.0,
                "thickness_rate_per_s": -1.0, "temperature_rate_k_per_s": -1.0,
                "largest_thickness_rate_per_s": 0.0, "largest_temperature_rate_k_per_s": 0.0}

    @staticmethod
    def record(book) -> dict:
        return book.skips[THERMO]

    def interval(self, book, must_run: bool) -> float:
        """Seconds the column step integrates now, or 0 when it is deferred."""
        rec = self.record(book)
        pending = float(rec["pending_s"]) + self.dt_thermo
        if not must_run and rec["thickness_rate_per_s"] >= 0:
            after = pending + self.dt_thermo   # pending time if deferred once more
            if (after <= self.max_factor * self.dt_thermo * (1.0 + 1e-12)
                    and rec["thickness_rate_per_s"] * after <= self.thickness_change
                    and rec["temperature_rate_k_per_s"] * after <= self.temperature_change):
                rec["pending_s"] = pending
                rec["deferred"] += 1
                return 0.0
        rec["pending_s"] = 0.0
        return pending

    def measured(self, book, dt: float, h_before, h_after, t_before, t_after) -> None:
        """Rates from one column step of ``dt`` seconds over the particles alive before it."""
        rec = self.record(book)
        rec["column_steps"] += 1
        rec["longest_step_s"] = max(float(rec["longest_step_s"]), float(dt))
        g = np.abs(h_after - h_before) / (dt * np.maximum(h_before, H_FLOOR))
        growth = float(np.max(g)) if g.size else 0.0
        temp = 0.0
        if t_before is not None and t_after is not None and t_before.size:
            temp = float(np.max(np.abs(t_after - t_before))) / dt
        if not (math.isfinite(growth) and math.isfinite(temp)):
            # a column stepped for the first time (its surface temperature was NaN before):
            # no rate yet, so the next column step runs
            rec["thickness_rate_per_s"] = rec["temperature_rate_k_per_s"] = -1.0
            return
        rec["thickness_rate_per_s"] = growth
        rec["temperature_rate_k_per_s"] = temp
        rec["largest_thickness_rate_per_s"] = max(float(rec["largest_thickness_rate_per_s"]), growth)
        rec["largest_temperature_rate_k_per_s"] = max(float(rec["largest_temperature_rate_k_per_s"]), temp)


def records(book) -> dict:
    """run.json entries of the two decisions above, with status and reason."""
    out = {}
    rec = book.skips.get(ADAPTIVE)
    if rec is not None and "max_factor" in rec:
        applied = int(rec["largest_factor"]) > 1
        out[ADAPTIVE] = {**rec, "status": "applied" if applied else "not applied",
                         "reason": (f"dynamics steps of k x {rec['base_dt_s']:g} s, k <= numerics.dt_max_factor = "
                                    f"{rec['max_factor']}, chosen from the CFL number (<= {rec['cfl']:g}), the "
                                    f"free-drift velocity's relative change over a step (<= {rec['forcing_change']:g})"
                                    f", the ice's relative change of concentration and thickness over a step "
                                    f"(<= {rec['deformation_change']:g})"
                                    + (f", the drag response time (k dt <= {rec['response']:g} tau)"
                                       if rec["response"] > 0 else "")
                                    + " and mEVP convergence; never across an output or thermodynamic time")}
    rec = book.skips.get(THERMO)
    if rec is not None and "max_factor" in rec:
        out[THERMO] = {**rec, "status": "applied" if rec["deferred"] else "not applied",
                       "reason": (f"a column step is deferred (its time integrated by the next) while the last "
                                  f"step's rates give a relative thickness change <= {rec['thickness_change']:g} "
                                  f"and a surface-temperature change <= {rec['temperature_change_k']:g} K over the "
                                  f"pending time, up to {rec['max_factor']} x {rec['dt_thermodynamics_s']:g} s; "
                                  "never at an output time")}
    return out


def attach(scene, model, simulation) -> None:
    """Give ``simulation`` the adaptive step and ``model`` the thermodynamics coarsening
    that ``scene.numerics`` asks for (nothing when their factors are 1)."""
    num = scene.numerics
    if num.step_factor_cap() > 1:
        simulation.time_stepper = AdaptiveSteps(num.step_factor_cap(), num.dt_cfl, num.dt_forcing_change,
                                                num.dt_response, num.dt_dynamics, num.dt_deformation_change)
        model.book.skips.setdefault(ADAPTIVE, simulation.time_stepper.describe())
    if num.coarsening_cap() > 1 and model.thermo is not None:
        model.thermo_coarsening = ThermoCoarsening(num.coarsening_cap(), num.thermo_thickness_change,
                                                   num.thermo_temperature_change_k, num.dt_thermodynamics)
        model.book.skips.setdefault(THERMO, model.thermo_coarsening.describe())
