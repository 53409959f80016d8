"""Output writers and their schedules (after Oceananigans' output writers).

A writer has ``initialise(simulation)``, ``write(simulation)`` and ``close(simulation)``.
The simulation calls ``write`` whenever the writer's schedule is due. A writer that
streams records into a file also supports restarts: ``flush()`` makes the file on
disk complete up to the last record (so a checkpoint can copy it), and
``resume(simulation, records)`` reopens such a copy and continues after ``records``.
Streaming writers hold records in memory (:class:`PendingRecords`) and write them in
blocks; ``flush`` and ``close`` write what is held first, so the file's content is the
same as with a write per record.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path

import numpy as np


#: a streaming writer keeps up to this many records in memory and writes them as one
#: block (a netCDF write per variable and record costs about 0.2 ms, a block's share of
#: it a fifth of that) ...
BLOCK_RECORDS = 24
#: ... or fewer, so that the records held stay under this many bytes (at least one record)
BLOCK_BYTES = 16 * 2 ** 20


class PendingRecords:
    """Records a writer has taken but not yet written: ``add`` returns True when the
    block is full (BLOCK_RECORDS, or BLOCK_BYTES of arrays) and should be written;
    ``take`` hands them over, oldest first, with the index of the first."""

    def __init__(self):
        self._records: list[dict] = []
        self._bytes = 0
        self.first = 0

    def __len__(self) -> int:
        return len(self._records)

    def add(self, index: int, record: dict) -> bool:
        if not self._records:
            self.first = index
        self._records.append(record)
        self._bytes += sum(getattr(v, "nbytes", 8) for v in record.values())
        return len(self._records) >= BLOCK_RECORDS or self._bytes >= BLOCK_BYTES

    def take(self) -> tuple[int, list[dict]]:
        records, first = self._records, self.first
        self._records, self._bytes = [], 0
        return first, records


@dataclass(frozen=True)
class IterationInterval:
    """Due every ``steps`` iterations, at iteration 0, and at the final iteration."""

    steps: int

    def __post_init__(self):
        if self.steps < 1:
            raise ValueError(f"a schedule needs at least one step between writes, got {self.steps}")

    def due(self, iteration: int, final_iteration: int) -> bool:
        return iteration % self.steps == 0 or iteration == final_iteration


def time_interval(hours: float, dt_seconds: float) -> IterationInterval:
    """A schedule every ``hours`` of model time for a step of ``dt_seconds``."""
    return IterationInterval(max(1, int(round(hours * 3600.0 / dt_seconds))))


@dataclass
class Snapshot:
    """What writers see of the model at one time: particle arrays in geographic terms."""

    time: np.datetime64          # UTC
    iteration: int
    lon: np.ndarray              # degrees east
    lat: np.ndarray              # degrees north
    x: np.ndarray                # m, local projection
    y: np.ndarray                # m
    u_east: np.ndarray           # m/s
    v_north: np.ndarray          # m/s
    mass: np.ndarray             # kg
    floe_thickness: np.ndarray   # m
    concentration: np.ndarray    # 1
    smoothing_length: np.ndarray  # m
    alive: np.ndarray            # bool


class Writer(ABC):
    """One output: a file written on a schedule."""

    def __init__(self, path: Path, schedule: IterationInterval):
        self.path = Path(path)
        self.schedule = schedule
        self.records = 0

    @abstractmethod
    def initialise(self, simulation) -> None:
        """Create the file (called once, before the first write)."""

    @abstractmethod
    def write(self, simulation) -> None:
        """Append the model's current state."""

    def flush(self) -> None:
        """Make the file on disk complete up to the last record."""

    def resume(self, simulation, records: int) -> None:
        """Reopen the file at ``self.path`` (restored from a checkpoint) holding ``records`` records."""
        raise NotImplementedError(f"{type(self).__name__} cannot resume")

    @abstractmethod
    def close(self, simulation) -> None:
        """Finish the file."""
