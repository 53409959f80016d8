"""Ensemble forecasts on dask.distributed and probabilistic platform risk (docs/ensemble.md).

- :func:`load_ensemble_scene` / :func:`ensemble_from_mapping`: a scene with an
  ``[ensemble]`` table -> (forecast.scene.Scene, :class:`EnsembleSettings`);
- :func:`draw_members`: the members' perturbations (reproducible from the seed);
- :func:`run_ensemble`: run the members as dask tasks and write the products;
- :func:`spatial_probability_score`: SPS against a reference field.

Names are imported on first use (PEP 562), so that the leaf module
:mod:`forecast.ensemble.section` can be imported by forecast.scene without a cycle.
"""
from __future__ import annotations

import importlib

_EXPORTS = {
    "EnsembleSettings": "section", "Perturbations": "section",
    "load_ensemble_scene": "settings", "ensemble_from_mapping": "settings",
    "MemberPerturbation": "perturbations", "draw_member": "perturbations", "draw_members": "perturbations",
    "run_ensemble": "runner", "EnsembleResult": "runner", "PRODUCTS": "runner", "PRODUCT_TYPES": "runner",
    "SCHEDULER_ENV": "runner",
    "spatial_probability_score": "sps", "ice_probability": "sps",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'forecast.ensemble' has no attribute '{name}'")
    return getattr(importlib.import_module(f"forecast.ensemble.{_EXPORTS[name]}"), name)
