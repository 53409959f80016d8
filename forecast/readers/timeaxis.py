"""The time axis of a file: decode any CF time units, check it, crop it to the run's
window and find the two slices that bracket a time."""
from __future__ import annotations

from bisect import bisect_right
from dataclasses import dataclass, field

import cftime
import numpy as np
import xarray as xr

from forecast.errors import InputError

_TIME_NAMES = ("valid_time", "time", "t", "Time", "TIME", "time_counter")


def format_time(value) -> str:
    return str(np.datetime_as_string(np.datetime64(value, "s"), unit="s")) + "Z"


def find_time_name(ds: xr.Dataset) -> str | None:
    """The time coordinate: the first of the usual names that is a dimension, else any
    dimension coordinate whose units read '<unit> since <date>'."""
    for name in _TIME_NAMES:
        if name in ds.dims and name in ds.variables:
            return name
    for name in ds.dims:
        if name in ds.variables and " since " in str(ds[name].attrs.get("units", "")):
            return name
    return None


def decode_times(path: str, ds: xr.Dataset, name: str) -> np.ndarray:
    """Times of coordinate ``name`` as datetime64[s] (UTC), from any CF units/calendar."""
    var = ds[name]
    units = var.attrs.get("units")
    calendar = var.attrs.get("calendar", "standard")
    if units is None or " since " not in str(units):
        raise InputError(path, f"time has units '{units}', expected '<unit> since <date>'", variable=name)
    raw = np.asarray(var.values)
    if raw.ndim != 1:
        raise InputError(path, f"time must be 1-D, found dimensions {var.dims}", variable=name)
    if not np.all(np.isfinite(raw.astype(float))):
        raise InputError(path, "time has missing values", variable=name)
    try:
        dates = cftime.num2date(raw, str(units), calendar=str(calendar), only_use_cftime_datetimes=True)
    except (ValueError, TypeError, OverflowError) as exc:
        raise InputError(path, f"cannot decode time units '{units}' calendar '{calendar}': {exc}",
                         variable=name) from None
    out = np.empty(np.size(dates), dtype="datetime64[us]")
    for k, date in enumerate(np.atleast_1d(dates)):
        # model calendars (noleap, 360_day, ...) label dates; their labels are taken as
        # UTC dates, which fails only for labels no real calendar has (30 February)
        try:
            out[k] = np.datetime64(f"{date.year:04d}-{date.month:02d}-{date.day:02d}T{date.hour:02d}:"
                                   f"{date.minute:02d}:{date.second:02d}.{date.microsecond:06d}", "us")
        except ValueError:
            raise InputError(path, f"time {date} in calendar '{calendar}' is not a real date",
                             variable=name) from None
    # to whole seconds, rounding (decoding float offsets leaves microsecond residues)
    return ((out.astype("int64") + 500_000) // 1_000_000).astype("datetime64[s]")


def check_monotonic(path: str, name: str, times: np.ndarray) -> None:
    """Times must increase strictly: duplicated and out-of-order times are refused."""
    steps = np.diff(times.astype("int64"))
    if np.any(steps == 0):
        k = int(np.flatnonzero(steps == 0)[0])
        raise InputError(path, f"duplicated time {format_time(times[k])} at indices {k} and {k + 1}",
                         variable=name)
    if np.any(steps < 0):
        k = int(np.flatnonzero(steps < 0)[0])
        raise InputError(path, f"time is not monotonic: {format_time(times[k + 1])} at index {k + 1} "
                         f"follows {format_time(times[k])}", variable=name)


#: a gap between records longer than this many times the axis's median spacing is refused
#: inside the run's window: more than two records missing in a row, where linear
#: interpolation would stand in for forcing the file does not have
GAP_FACTOR = 3.0


def check_gaps(path: str, name: str, times: np.ndarray) -> None:
    """Refuse a gap longer than GAP_FACTOR x the median spacing (``times`` increasing)."""
    if times.size < 3:
        return
    steps = np.diff(times.astype("int64"))
    usual = float(np.median(steps))
    k = int(np.argmax(steps))
    if steps[k] > GAP_FACTOR * usual:
        raise InputError(path, f"the time axis has a gap of {steps[k] / 3600:g} h from {format_time(times[k])} "
                         f"to {format_time(times[k + 1])} inside the run (its records are {usual / 3600:g} h "
                         "apart elsewhere); the forcing would be interpolated across it: fill the gap or "
                         "give a complete file", variable=name)


@dataclass
class TimeAxis:
    """Decoded, checked and cropped time axis.

    ``indices`` are the file indices of the kept slices; ``times`` their times;
    ``file_start``/``file_end`` the whole file's range (for messages).
    """

    path: str
    name: str
    times: np.ndarray
    indices: np.ndarray
    file_start: np.datetime64
    file_end: np.datetime64
    _seconds: list = field(default=None, init=False, repr=False, compare=False)

    @classmethod
    def from_dataset(cls, path, ds, name, window=None) -> "TimeAxis":
        times = decode_times(path, ds, name)
        if times.size == 0:
            raise InputError(path, "time axis is empty", variable=name)
        check_monotonic(path, name, times)
        indices = np.arange(times.size)
        if window is not None:
            start, end = (np.datetime64(w, "s") for w in window)
            first = max(int(np.searchsorted(times, start, side="right")) - 1, 0)
            last = min(int(np.searchsorted(times, end, side="left")), times.size - 1)
            first = min(first, last)
            indices = indices[first:last + 1]
        check_gaps(path, name, times[indices])
        return cls(path, name, times[indices], indices, times[0], times[-1])

    @property
    def start(self):
        return self.times[0]

    @property
    def end(self):
        return self.times[-1]

    def step_seconds(self) -> float:
        """The (uniform) spacing of the axis, seconds; refused when not uniform."""
        if self.times.size < 2:
            raise InputError(self.path, "a single time step: cannot tell the accumulation period",
                             variable=self.name)
        steps = np.diff(self.times.astype("int64"))
        if np.ptp(steps) != 0:
            raise InputError(self.path, "accumulated variable on a non-uniform time axis", variable=self.name)
        return float(steps[0])

    def bracket(self, time, variable: str | None = None):
        """(position of t0, position of t1, weight of t1, 1/(t1 - t0) in 1/s) for ``time``.

        The search runs on the axis as integer seconds (a Python list, bisected): the same
        integers as the datetime64[s] arithmetic, so the same weights to the last bit,
        at a fraction of the per-call cost of numpy scalars."""
        if self._seconds is None:
            self._seconds = self.times.astype("int64").tolist()
        seconds = self._seconds
        t = int(np.datetime64(time, "s").astype("int64"))
        if t < seconds[0] or t > seconds[-1]:
            raise InputError(self.path, f"time {format_time(np.datetime64(t, 's'))} is outside the forcing, "
                             f"which covers {format_time(self.times[0])} .. {format_time(self.times[-1])}",
                             variable=variable)
        n = len(seconds)
        if n == 1:
            return 0, 0, 0.0, 0.0
        upper = min(max(bisect_right(seconds, t), 1), n - 1)
        lower = upper - 1
        span = float(seconds[upper] - seconds[lower])
        weight = float(t - seconds[lower]) / span
        return lower, upper, weight, 1.0 / span
