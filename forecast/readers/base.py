"""The reader interface (after OpenDrift): a reader says which variables it has and
what space and time it covers, and samples them at points.

Variables are named by CF standard_name throughout (``eastward_wind``,
``sea_ice_area_fraction``, ...); units are the canonical ones of the input table in
shared CONTRACT.md (m/s, degC, W/m2, fraction 1, m).
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np


@dataclass
class Coverage:
    """Where and when a reader has data."""

    lon_min: float
    lat_min: float
    lon_max: float
    lat_max: float
    time_start: np.datetime64 | None = None   # None for time-independent data
    time_end: np.datetime64 | None = None


class Reader(ABC):
    """One input file (or constant/analytic source) behind one interface."""

    name: str = "reader"
    path: str | None = None
    #: standard_name -> human description of where it came from (variable name, unit conversion)
    provenance: dict[str, str]
    #: for ocean currents: why the file already holds the tidal currents (None: it does not
    #: say so), so that a tides file is not added on top (``layouts.tides_included``)
    tides_included: str | None = None

    def __init__(self):
        self.provenance = {}

    @property
    @abstractmethod
    def variables(self) -> tuple[str, ...]:
        """CF standard names this reader can serve."""

    @property
    @abstractmethod
    def coverage(self) -> Coverage:
        """Spatial box and time range covered."""

    @abstractmethod
    def get(self, names, time: np.datetime64, lon: np.ndarray, lat: np.ndarray) -> dict[str, np.ndarray]:
        """Values of ``names`` at ``time`` and points (lon, lat), in canonical units."""

    def close(self) -> None:
        """Release open files (a long-running service opens many); a no-op by default."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


@dataclass
class ConstantReader(Reader):
    """Spatially and temporally constant values: the test double, and the way a scene
    sets a uniform forcing."""

    values: dict[str, float] = field(default_factory=dict)
    name: str = "constant"

    def __post_init__(self):
        Reader.__init__(self)
        self.provenance = {k: f"constant {v}" for k, v in self.values.items()}

    @property
    def variables(self):
        return tuple(self.values)

    @property
    def coverage(self):
        return Coverage(-180.0, -90.0, 360.0, 90.0, None, None)

    def get(self, names, time, lon, lat):
        lon = np.asarray(lon, float)
        return {n: np.full(lon.shape, float(self.values[n])) for n in names}
