"""Skipping what a scene does not need, and adapting a step that did not converge.

Two decisions the forecast makes around the solver (never inside its kernels), each
recorded in run.json (``bookkeeping.skips``) with its reason and counts; their speed
gained and error added are measured in docs/bench/pipeline.md.

**Rheology active set at scene level** (:class:`StressBound`). The divergence of the
vertically integrated stress is bounded by the largest strength over the shortest
length it can vary across. With the plastic stresses inside the yield ellipse
(|sigma_ij| <= P) and the SPH divergence of a field that changes by P over one
smoothing length l (a factor 2 for the sum of the two one-sided kernel terms),

    F_max = 2 max_k (P_k / l_k),      P_k = P0 hbar_k exp(-C (1 - A_k))      (N/m2)

A force per area F changes the velocity of ice held by quadratic water drag by at
most its speed against still water, ``sqrt(F / (rho_w C_w))`` (the drag's response is
weakest when the ice moves with the water; with a relative speed V already present the
change is F / (2 rho_w C_w V), smaller). So when

    delta_u = sqrt(F_max / (rho_w C_w)) <= numerics.free_drift_below_m_s     (default 1 mm/s)

no particle's velocity can differ from free drift by more than that, and the step runs
as free drift (no mEVP iterations). The bound is re-evaluated from the current state
at every check (every ``CHECK_EVERY_S`` of model time), so ice that converges and
strengthens switches the rheology back on. Without water drag (C_w = 0) there is no
bound and the rheology always runs.

**mEVP non-convergence adapted** (:class:`StepSplitter`). A viscous-plastic step whose
mEVP solve ends at its iteration cap with a residual above
``numerics.mevp_adapt_residual`` (default 5e-5 m/s: docs/bench/pareto.md measures the
seed case within 0.7 % of its reference at a tolerance of 5e-5 m/s and 7.4 % off at
1e-4; never below the scene's own tolerance) is undone and redone, first at the same dt with ``ITERATION_FACTOR``
times the cap, then as 2, 4, ... up to 2**``numerics.max_step_splits`` equal substeps
with that cap, each with its forcing at its own middle (mEVP converges in fewer
iterations at a smaller dt: its relaxation alpha grows as sqrt(dt)). If the finest
split still ends above the limit, that result is kept with a warning, and the next
``SPLIT_HOLD_STEPS`` viscous-plastic steps that end above the limit are kept as they are,
without the redo: ice jammed so that no split meets the limit (a closed basin packed by
the wind) would otherwise pay the cap 15 times over at every step, 1 + 4 x (1 + 2 + 4 + 8)
solves, for a result kept above the limit all the same. Then one step tries the split
again. A run whose splits all meet the limit is unchanged to the bit.

**mEVP fallback relaxation held** (:class:`RelaxationHold`). With the error rule the
solver iterates at the small c~ of ``numerics.mevp_alpha_scale`` (0.2) and redoes, from
the step's start, a solve that stalls above the error bound at its fallback c~ (0.5):
the stalled attempt's iterations are lost. Where the ice stays in the state that stalls
it (the Bohai storm's peak, docs/bench/bohai-peak.md), every step pays them again. So
after a step with such a redo the next ``numerics.mevp_fallback_hold`` (20) viscous-plastic
steps solve at the fallback c~ directly (the same solve the redo runs, to the same bound
or cap); then one step tries the small c~ again (redone: another hold). A held solve
that meets the bound before its cap ends the hold at once: the ice no longer stalls the
small c~, which then needs fewer iterations. The products change only where a held step
would have converged at the small c~ (both within the error bound).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from forecast.timestep import records as timestep_records, starts_at_multiple

#: the mEVP iteration cap of a redone step, times the scene's cap (mEVP needs iterations
#: in proportion to its relaxation alpha, so a capped solve short by a few times is
#: finished at the same dt; beyond that the step is split)
ITERATION_FACTOR = 4.0
#: viscous-plastic steps kept unsplit after a split that could not meet the limit
#: (module docstring); 20 steps are an hour at the Bohai storm's 180 s
SPLIT_HOLD_STEPS = 20
#: model seconds between evaluations of the stress bound (cheap: one pass over the particles)
CHECK_EVERY_S = 600.0


def max_stress_divergence(state, params) -> float:
    """F_max = 2 max (P / l) over alive particles, N/m2 (module docstring); 0 without ice."""
    alive = state.alive
    if not alive.any():
        return 0.0
    hbar = state.mean_thickness[alive]
    concentration = state.concentration[alive]
    strength = params.ice_strength * hbar * np.exp(-params.strength_concentration_exponent * (1.0 - concentration))
    ratio = strength / state.smoothing_length[alive]
    ratio = ratio[np.isfinite(ratio)]
    return float(2.0 * ratio.max()) if ratio.size else 0.0


def stress_speed_bound(state, params) -> float:
    """delta_u = sqrt(F_max / (rho_w C_w)), m/s: the largest velocity change internal
    stress can cause against the water drag; inf without water drag."""
    if params.water_drag <= 0.0:
        return math.inf
    return math.sqrt(max_stress_divergence(state, params) / (params.water_density * params.water_drag))


@dataclass
class StressBound:
    """Decides, every ``check_every`` steps, whether the stress solver is needed; the
    counts live in the run's Bookkeeping (so checkpoints carry them)."""

    params: object
    threshold_m_s: float
    check_every: int

    def free_drift(self, state, iteration: int, book, steps: int = 1) -> bool:
        """True when the step from base iteration ``iteration`` over ``steps`` base steps
        may run as free drift (re-checked when those steps hold a multiple of check_every)."""
        if book.free_drift_now < 0 or starts_at_multiple(iteration, steps, self.check_every):
            bound = stress_speed_bound(state, self.params)
            book.stress_bound_max_m_s = max(book.stress_bound_max_m_s, bound)
            free = int(bound <= self.threshold_m_s)
            if book.free_drift_now >= 0 and free != book.free_drift_now:
                book.rheology_switches += 1
            book.free_drift_now = free
        if book.free_drift_now:
            book.free_drift_steps += 1
        else:
            book.rheology_steps += 1
        return bool(book.free_drift_now)

    def describe(self) -> dict:
        return {"threshold_m_s": self.threshold_m_s, "checked_every_steps": self.check_every}


@dataclass
class StepSplitter:
    """Redoes a step whose mEVP solve stopped unconverged as 2**k substeps."""

    residual_limit: float
    max_splits: int
    iteration_factor: float = ITERATION_FACTOR
    hold_steps: int = SPLIT_HOLD_STEPS

    def needs_split(self, diag) -> bool:
        residual = getattr(diag, "residual", None)
        return bool(self.residual_limit > 0 and residual is not None and np.isfinite(residual)
                    and residual > self.residual_limit)

    def holding(self, book) -> bool:
        """True while the steps after an unresolved split are kept unsplit; counts the step."""
        if book.split_hold_left <= 0:
            return False
        book.split_hold_left -= 1
        return True

    def describe(self) -> dict:
        return {"residual_limit_m_s": self.residual_limit, "max_splits": self.max_splits,
                "iteration_factor": self.iteration_factor, "hold_steps_after_unresolved": self.hold_steps}


@dataclass
class RelaxationHold:
    """Holds the mEVP fallback c~ for ``hold_steps`` steps after a solve was redone at it
    (module docstring). ``held``: the rheology at the fallback c~ (built once). Its state
    and counts live in the run's Bookkeeping (so checkpoints carry them)."""

    hold_steps: int
    held: object
    base_alpha_scale: float

    @classmethod
    def for_rheology(cls, rheology, hold_steps: int) -> "RelaxationHold | None":
        """The hold for ``rheology``, or None where it never redoes a solve at a larger c~
        (not mEVP with the error rule, no fallback c~, or hold_steps 0)."""
        fallback = getattr(rheology, "fallback_alpha_scale", None)
        base = getattr(rheology, "alpha_scale", None)
        if (hold_steps <= 0 or fallback is None or base is None or not fallback > base
                or getattr(rheology, "method", None) != "mevp" or getattr(rheology, "stopping", None) != "error"):
            return None
        return cls(int(hold_steps), replace(rheology, alpha_scale=float(fallback)), float(base))

    def holding(self, book) -> bool:
        """True when the next viscous-plastic step solves at the fallback c~."""
        return book.relaxation_hold_left > 0

    def after(self, book, diags, held: bool) -> None:
        """Update the hold after a viscous-plastic step whose accepted diagnostics are ``diags``."""
        redone = sum(int(getattr(d, "mevp_fallbacks", 0) or 0) for d in diags)
        if held:
            book.held_steps += 1
            book.relaxation_hold_left -= 1
            if book.relaxation_hold_left and self.converged(diags):
                book.relaxation_hold_left = 0
                book.holds_ended_early += 1
            book.relaxation_probe = int(book.relaxation_hold_left == 0)
            return
        if book.relaxation_probe:
            book.hold_probes += 1
            book.hold_probes_redone += int(redone > 0)
        book.relaxation_probe = 0
        if redone:
            book.relaxation_hold_left = self.hold_steps
            book.hold_starts += 1

    def converged(self, diags) -> bool:
        """True when every solve of a held step ended below its iteration cap (so at the
        error bound): each diagnostics' iterations under its substeps times the cap."""
        cap = int(getattr(self.held, "max_iterations", 0) or 0)
        return cap > 0 and all(int(getattr(d, "iterations", 0) or 0) < max(1, int(getattr(d, "substeps", 1) or 1)) * cap
                               for d in diags)

    def describe(self) -> dict:
        return {"hold_steps": self.hold_steps, "alpha_scale": self.base_alpha_scale,
                "fallback_alpha_scale": float(self.held.alpha_scale)}


def dynamic_records(book) -> dict:
    """run.json entries of the two decisions above, and of retired particles, from the run's counts."""
    out = {"retired_particles": retired_record(book)}
    active = book.skips.get("rheology_active_set")
    if active is not None and "threshold_m_s" in active:
        out["rheology_active_set"] = {
            **active,
            "status": "applied" if book.free_drift_steps else "not applied",
            "reason": ("free drift while internal stress can change velocities by at most "
                       f"numerics.free_drift_below_m_s = {active['threshold_m_s']:g} m/s, bounded by "
                       f"sqrt(2 max(P/l) / (rho_w C_w)): largest bound seen {book.stress_bound_max_m_s:.3g} m/s"),
            "free_drift_steps": book.free_drift_steps, "rheology_steps": book.rheology_steps,
            "switches": book.rheology_switches}
    split = book.skips.get("mevp_step_splitting")
    if split is not None and "residual_limit_m_s" in split:
        out["mevp_step_splitting"] = {
            **split,
            "status": "applied" if book.split_steps else "not applied",
            "reason": ("a viscous-plastic step whose mEVP solve ended above numerics.mevp_adapt_residual = "
                       f"{split['residual_limit_m_s']:g} m/s is redone with {split['iteration_factor']:g} times "
                       f"the iteration cap, then as up to 2^{split['max_splits']} equal substeps"),
            "adapted_steps": book.split_steps, "largest_split": book.largest_split,
            "substeps_run": book.substeps_run, "discarded_iterations": book.discarded_iterations,
            "still_above_after_finest_split": book.split_unresolved,
            "kept_unsplit_after_unresolved": book.split_skipped}
    hold = book.skips.get("mevp_fallback_hold")
    if hold is not None and "hold_steps" in hold:
        out["mevp_fallback_hold"] = {
            **hold,
            "status": "applied" if book.held_steps else "not applied",
            "reason": (f"after an mEVP solve at c~ {hold['alpha_scale']:g} was redone at its fallback c~ "
                       f"{hold['fallback_alpha_scale']:g} (stalled above the error bound), the next "
                       f"numerics.mevp_fallback_hold = {hold['hold_steps']} viscous-plastic steps solve at "
                       f"{hold['fallback_alpha_scale']:g} directly (ended early by a held solve that meets the "
                       f"error bound before its cap), then one step tries {hold['alpha_scale']:g} again"),
            "held_steps": book.held_steps, "holds": book.hold_starts, "holds_ended_early": book.holds_ended_early,
            "probes": book.hold_probes, "probes_redone": book.hold_probes_redone,
            "redone_solves": book.fallback_solves,
            "redone_solves_discarded_iterations": book.fallback_discarded_iterations}
    active_set = book.skips.get("mevp_active_set")
    if active_set is not None and "bound_m_s" in active_set:
        iterated, left = book.mevp_active_particle_steps, book.mevp_inactive_particle_steps
        out["mevp_active_set"] = {
            "bound_m_s": active_set["bound_m_s"],
            "status": "applied" if left else "not applied",
            "reason": ("inside each mEVP solve, particles whose internal stress can change their velocity by at "
                       f"most {active_set['bound_m_s']:g} m/s (dt sum_j |grad W_kj| max(m) (c_e P / M^2), "
                       "solver.rheology.viscous_plastic.stress_speed_bounds) take the free-drift velocity instead "
                       "of pseudo-iterations"),
            "iterated_particle_steps": int(iterated), "free_drift_particle_steps": int(left),
            "free_drift_fraction": float(left / (iterated + left)) if iterated + left else 0.0}
    out.update(timestep_records(book))
    return out


def static_records(scene, inputs, dynamics) -> dict:
    """run.json entries of the skips decided before the run starts: neighbour-list reuse,
    tidal constituents dropped, products not asked for."""
    out = {}
    skin = float(getattr(dynamics, "neighbour_skin", 0.0))
    out["neighbour_skin"] = (
        {"status": "applied", "skin_fraction_of_l": skin,
         "reason": f"free drift without coast or walls: lists of pairs within (support + {skin:g}) l are reused "
                   f"until a particle has moved {skin:g} l / 2"}
        if skin > 0 else
        {"status": "not applied",
         "reason": "the lists are rebuilt every step: the rheology needs its stress gradients on current pairs, or "
                   "coast/wall mirror ghosts move with the particles"})
    dropped = {}
    for reader in inputs.environment.readers.get("tides", []):
        dropped.update(getattr(reader, "dropped", {}) or {})
    if scene.forcing.tides is not None:
        out["tidal_constituents"] = {
            "status": "applied" if dropped else "not applied",
            "dropped_peak_m_s": {k: float(v) for k, v in dropped.items()},
            "reason": "constituents whose largest current amplitude inside the box is below the reader's threshold "
                      "(forecast.readers.tidal.DEFAULT_MIN_AMPLITUDE) are not summed"}
    rheology = getattr(dynamics, "rheology", None)
    if getattr(rheology, "needs_stress", False) and hasattr(rheology, "active_set_bound"):
        bound = rheology.tolerance if rheology.active_set_bound is None else rheology.active_set_bound
        out["mevp_active_set"] = {"bound_m_s": float(bound)}
    from forecast.scene import PRODUCT_NAMES

    asked = set(scene.output.products)
    figures = "report.html" in asked
    out["products"] = {
        "status": "applied" if len(asked) < len(PRODUCT_NAMES) else "not applied",
        "asked": sorted(asked),
        "reason": ("only the asked-for products are published; the map and time-series figures are drawn only "
                   "with report.html" + ("" if figures else " (not asked: skipped)"))}
    return out


def retired_record(book) -> dict:
    """Particles retired (melted out or left the open boundary): no longer stepped."""
    retired = int(book.melted_out + book.left_domain)
    return {"status": "applied" if retired else "not applied", "melted_out": int(book.melted_out),
            "left_domain": int(book.left_domain),
            "reason": "retired particles keep their slot (alive = false) and take no part in the dynamics, "
                      "thermodynamics or gridding"}
