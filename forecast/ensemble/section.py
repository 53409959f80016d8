"""The ``[ensemble]`` scene section as pydantic models: member count, perturbation
spreads, seed (docs/ensemble.md). A leaf module (pydantic only), so that the scene model
can hold it as a field; loading scenes with it is :mod:`forecast.ensemble.settings`.

Every spread is declared once as a pydantic ``Field`` (units, bounds, default); the
forms of the perturbations are in :mod:`forecast.ensemble.perturbations`. A spread of 0
switches that perturbation off.
"""
from __future__ import annotations

from datetime import datetime, timezone

from pydantic import BaseModel, ConfigDict, Field, field_validator

SECTION = "ensemble"


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True, allow_inf_nan=False)


class Perturbations(_Section):
    """Standard deviations of the member perturbations (constant in space and time per member)."""

    wind_speed: float = Field(
        0.15, ge=0.0, le=1.0,
        description="sigma of ln(wind speed factor), 1: U' = s U with s = exp(sigma z - sigma^2/2) "
                    "(mean 1; 0.15 is the order of 10-m reanalysis wind-speed errors).")
    wind_direction_deg: float = Field(
        15.0, ge=0.0, le=90.0, description="sigma of the wind direction rotation, degrees (counter-clockwise > 0).")
    current_amplitude: float = Field(
        0.2, ge=0.0, le=1.0, description="sigma of ln(current amplitude factor), 1 (ocean and tidal currents).")
    current_phase_deg: float = Field(
        15.0, ge=0.0, le=180.0,
        description="sigma of the shift added to every tidal constituent's Greenwich phase lag, degrees "
                    "(15 degrees of M2 is 31 minutes).")
    thickness: float = Field(
        0.2, ge=0.0, le=1.0, description="sigma of ln(initial thickness factor), 1 (mean-preserving lognormal).")
    concentration: float = Field(
        0.05, ge=0.0, le=0.5, description="sigma of the additive initial concentration offset, 1 (seeded ice "
                                          "cells only unless concentration_crosses_threshold; clipped).")
    concentration_crosses_threshold: bool = Field(
        False,
        description="Let the concentration offset move cells across ice.min_concentration (thin ice below it "
                    "seeded, or pack ice above it removed). Default false: cells below the threshold keep their "
                    "value and cells at or above it stay in [min_concentration, 1], so every member seeds the "
                    "control's ice and the ice-edge uncertainty is ice_edge_shift_m's (docs/ensemble.md).")
    ice_edge_shift_m: float = Field(
        2000.0, ge=0.0, le=50000.0,
        description="sigma of each component of the translation of the initial ice field, m (about one "
                    "ice-chart grid cell).")
    air_drag: float = Field(0.2, ge=0.0, le=1.0, description="sigma of ln(C_a factor), 1.")
    water_drag: float = Field(0.2, ge=0.0, le=1.0, description="sigma of ln(C_w factor), 1.")


class EnsembleSettings(_Section):
    members: int = Field(20, ge=1, le=1000, description="Number of members (member 0 is the control when control).")
    seed: int = Field(0, ge=0, le=2 ** 63 - 1,
                      description="Seed of the member draws: the same seed, the same products.")
    control: bool = Field(True, description="Member 0 runs unperturbed (the deterministic forecast).")
    perturbations: Perturbations = Field(default_factory=Perturbations)
    truncation: float = Field(3.0, gt=0.0, le=10.0,
                              description="Standard-normal draws are clipped to +-truncation, 1.")
    retries: int = Field(3, ge=0, le=20, description="dask retries of a member whose task raised.")
    reference: str | None = Field(
        None, description="NetCDF with sea_ice_area_fraction to score against (SPS); relative to the scene file.")
    reference_time: datetime | None = Field(
        None, description="Time of the reference field, UTC (default: the end of the run).")
    quantiles: list[float] = Field(default_factory=lambda: [0.05, 0.25, 0.5, 0.75, 0.95],
                                   description="Quantile levels of the platform thickness and load, 1.")

    @field_validator("quantiles")
    @classmethod
    def _levels(cls, levels):
        if not levels or any(not 0.0 <= q <= 1.0 for q in levels):
            raise ValueError(f"quantile levels must lie in 0..1, got {levels}")
        return sorted(levels)

    @field_validator("reference_time")
    @classmethod
    def _utc(cls, value):
        if value is None:
            return None
        return value.replace(tzinfo=timezone.utc) if value.tzinfo is None else value.astimezone(timezone.utc)
