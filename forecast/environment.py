"""The environment: one place that resolves each forcing variable across the readers
in priority order, records which reader served it, and samples it at particles.

Sea-water velocity is the exception to "first reader wins": the ocean readers' current
(first one that has it) and the tides readers' current (all of them) are added, because
tidal harmonic constants describe the part of the flow that a non-tidal ocean product
leaves out. (An ocean product that already includes tides, such as CMEMS merged hourly
currents, must not be combined with a tides file; the scene decides.)
"""
from __future__ import annotations

import numpy as np
from numba import njit

from forecast.errors import InputError
from forecast.interpolate import _regular_point, _wrap
from forecast.readers.base import Reader
from forecast.readers.names import VARIABLES
from forecast.readers.timeaxis import format_time
from forecast.tides import harmonic_point

WATER = ("eastward_sea_water_velocity", "northward_sea_water_velocity")
#: roles searched, in order, for a variable (readers within a role keep their given order)
ROLE_ORDER = ("ice", "atmosphere", "ocean", "tides")


def _file(reader: Reader) -> str:
    return reader.path or reader.name


class Environment:
    """Forcing at particle positions from a set of readers.

    readers: role -> reader or list of readers in priority order (roles "ice",
    "atmosphere", "ocean", "tides"). ``provenance`` maps each variable served so far to
    the reader, file and variable that served it.
    """

    def __init__(self, readers: dict[str, Reader | list[Reader]]):
        self.readers: dict[str, list[Reader]] = {}
        for role, value in readers.items():
            if value is None:
                continue
            self.readers[role] = list(value) if isinstance(value, (list, tuple)) else [value]
        self.provenance: dict[str, str] = {}
        self._candidate_cache: dict[str, list] = {}
        self._wind_water_plan = None     # (wind reader, tides reader or None), or False (wind_and_water)

    def close(self) -> None:
        """Close every reader's files."""
        for _, reader in self._all():
            reader.close()

    # -- resolution ---------------------------------------------------------------------
    def _all(self):
        for role in ROLE_ORDER + tuple(r for r in self.readers if r not in ROLE_ORDER):
            for reader in self.readers.get(role, []):
                yield role, reader

    def _candidates(self, name):
        """(role, reader) pairs holding ``name``, in priority order (kept per name: the
        readers and what they serve are fixed once the environment is built)."""
        found = self._candidate_cache.get(name)
        if found is None:
            found = self._candidate_cache[name] = [(role, r) for role, r in self._all() if name in r.variables]
        return found

    def _ocean_and_tides(self, name):
        """(ocean readers, tides readers) holding ``name`` (kept per name, as _candidates)."""
        key = ("water", name)
        found = self._candidate_cache.get(key)
        if found is None:
            found = self._candidate_cache[key] = (
                [r for r in self.readers.get("ocean", []) if name in r.variables],
                [r for r in self.readers.get("tides", []) if name in r.variables])
        return found

    def _water_readers(self, name, time=None):
        """The ocean reader serving ``time`` (the first that covers it) plus every tides
        reader. (With one ocean reader or none the time cannot change the choice.)"""
        ocean, tides = self._ocean_and_tides(name)
        if time is not None and len(ocean) > 1:
            t = np.datetime64(time, "s")
            ocean = [r for r in ocean if _covers(r, t, t)] or ocean
        return ocean[:1] + tides

    def _resolve(self, name, time=None):
        """Readers serving ``name``: the first that has it (covering ``time`` when given),
        or for sea-water velocity the first ocean reader plus every tides reader."""
        if name in WATER:
            return self._water_readers(name)
        candidates = self._candidates(name)
        if time is not None and len(candidates) > 1:    # one candidate serves every time
            t = np.datetime64(time, "s")
            covering = [(role, r) for role, r in candidates if _covers(r, t, t)]
            candidates = covering or candidates
        return [candidates[0][1]] if candidates else []

    def has(self, name) -> bool:
        return bool(self._resolve(name))

    def require(self, names, t0, t1):
        """Check that every variable in ``names`` is served over [t0, t1].

        Raises InputError naming the file(s) and variable: for a missing variable it
        lists what each file holds; for a time gap it prints both time ranges."""
        for name in names:
            if name not in VARIABLES:
                raise ValueError(f"unknown variable '{name}'")
            start, end = np.datetime64(t0, "s"), np.datetime64(t1, "s")
            if name in WATER:
                ocean, tides = self._ocean_and_tides(name)
                # the ocean readers take turns in time; every tides reader adds
                groups = [(readers, every) for readers, every in ((ocean, False), (tides, True)) if readers]
            else:
                groups = [([r for _, r in self._candidates(name)], False)]
            if not groups or not groups[0][0]:
                raise InputError(self._files() or None, self._missing_message(name), variable=name)
            parts = []
            for readers, every in groups:
                used = _serving(readers, start, end) if not every else \
                    (readers if all(_covers(r, start, end) for r in readers) else None)
                if used is None:
                    short = [r for r in readers if not _covers(r, start, end)] if every else readers
                    raise InputError(", ".join(_file(r) for r in short), _gap_message(short, start, end),
                                     variable=", ".join(dict.fromkeys(_var_name(r, name) for r in short)))
                parts.append(" then ".join(r.provenance.get(name, _file(r)) for r in used))
            self.provenance[name] = " + ".join(parts)

    def _files(self):
        return ", ".join(_file(r) for _, r in self._all())

    def _missing_message(self, name):
        spec = VARIABLES[name]
        held = "; ".join(f"{_file(r)} has {', '.join(r.variables) or 'nothing usable'}" for _, r in self._all())
        return (f"missing required variable {name} (standard_name {spec.standard_name} or names "
                f"{', '.join(spec.product_names)}); {held or 'no input files given'}")

    # -- sampling -----------------------------------------------------------------------
    def sample(self, names, time, lon, lat) -> dict[str, np.ndarray]:
        """Values of ``names`` (canonical units) at ``time`` and points (lon, lat)."""
        lon = np.asarray(lon, float)
        lat = np.asarray(lat, float)
        out: dict[str, np.ndarray] = {}
        plain = [n for n in names if n not in WATER]
        groups: dict[int, tuple[Reader, list[str]]] = {}
        for name in plain:
            readers = self._resolve(name, time)
            if not readers:
                raise InputError(self._files() or None, self._missing_message(name), variable=name)
            reader = readers[0]
            groups.setdefault(id(reader), (reader, []))[1].append(name)
            self.provenance.setdefault(name, reader.provenance.get(name, _file(reader)))
        for reader, group in groups.values():
            out.update(reader.get(group, time, lon, lat))
        water = [n for n in names if n in WATER]
        if water:
            u, v, _, _ = self.water_velocity(time, lon, lat)
            values = {WATER[0]: u, WATER[1]: v}
            out.update({n: values[n] for n in water})
        return {n: out[n] for n in names}

    def wind_and_water(self, time, lon, lat, alive=None):
        """The wind (east, north), the water velocity (east, north) and its time rate at
        the points where ``alive`` is True (every point when None), as ``sample`` of the
        two wind components and ``water_velocity`` give them, to the last bit, in one
        compiled pass: (6, n_alive) float64, or None where that pass does not apply (then
        call those two). It applies when one gridded reader on a regular grid serves both
        wind components at every time, no ocean reader serves currents and at most one
        tides reader (on a regular grid, taking its point path) does."""
        plan = self._wind_water_plan
        if plan is None:
            plan = self._wind_water_plan = self._plan_wind_water()
        if plan is False:
            return None
        lon = np.asarray(lon)
        lat = np.asarray(lat)
        if lon.dtype != np.float64 or lat.dtype != np.float64 or lon.ndim != 1 or lat.shape != lon.shape:
            return None
        if alive is None:
            alive = np.ones(lon.shape[0], np.bool_)
        elif alive.dtype != np.bool_ or alive.shape != lon.shape:
            return None
        n_alive = int(np.count_nonzero(alive))
        wind, tides = plan
        tide_args = _NO_TIDES
        if tides is not None:
            harmonics = tides.harmonics
            if n_alive < 2 or n_alive > harmonics.eastward[0].size:
                return None    # one point: numpy's pairwise sum; more points than cells: the grid path
            rotor = harmonics._rotor(np.datetime64(time, "ns"))
            lon0, dlon, lat0, dlat = tides.geometry.regular
            tide_args = (True, harmonics.real_stack(), float(tides.geometry.centre), lon0,
                         1.0 / dlon if dlon else 0.0, lat0, 1.0 / dlat if dlat else 0.0, rotor.real.copy(),
                         rotor.imag.copy(), harmonics.omega * rotor.imag, harmonics.omega * rotor.real)
        lower, upper, weight, inv_dt = wind._bracket(time, _WIND)
        wind._retain({lower, upper})
        lon0, dlon, lat0, dlat = wind.geometry.regular
        out = np.empty((6, n_alive))
        _wind_and_tides(alive, lon, lat, wind._stack(_WIND, lower), wind._stack(_WIND, upper), float(weight),
                        float(inv_dt), float(wind.geometry.centre), lon0, 1.0 / dlon if dlon else 0.0, lat0,
                        1.0 / dlat if dlat else 0.0, *tide_args, out)
        return out

    def _plan_wind_water(self):
        """(wind reader, tides reader or None) for :meth:`wind_and_water`, or False; sets
        the provenance of the four variables as ``sample`` and ``water_velocity`` do."""
        from forecast.readers.gridded import GriddedReader
        from forecast.readers.tidal import TidalReader

        if type(self).sample is not Environment.sample or type(self).water_velocity is not Environment.water_velocity:
            return False   # a subclass that serves the forcing otherwise
        found = [self._candidates(name) for name in _WIND]
        if any(len(c) != 1 for c in found) or found[0][0][1] is not found[1][0][1]:
            return False
        wind = found[0][0][1]
        if (type(wind) is not GriddedReader or wind.time_axis is None or wind.geometry.regular is None
                or wind.flag_name is not None):
            return False
        ocean, tides = self._ocean_and_tides(WATER[0])
        if ocean or len(tides) > 1 or any(WATER[1] not in r.variables for r in tides):
            return False
        tide = tides[0] if tides else None
        if tide is not None and (type(tide) is not TidalReader or tide.geometry.regular is None):
            return False
        for name in _WIND:
            self.provenance.setdefault(name, wind.provenance.get(name, _file(wind)))
        for name in WATER:
            self.provenance[name] = (" + ".join(r.provenance.get(name, _file(r)) for r in tides)
                                     or "none (no ocean or tides input: still water)")
        return wind, tide

    def water_velocity(self, time, lon, lat):
        """(u_east, v_north, du/dt, dv/dt): surface current in m/s and its local time
        rate in m/s2, the sum of the first ocean reader and every tides reader; zeros
        when neither is given. The ocean rate is the slope between its bracketing time
        slices (the exact rate of the linear-in-time interpolant)."""
        lon = np.asarray(lon, float)
        lat = np.asarray(lat, float)
        totals = [np.zeros(lon.shape) for _ in range(4)]
        parts = []
        for reader in self._water_readers(WATER[0], time):
            if WATER[1] not in reader.variables:
                continue
            if hasattr(reader, "get_with_rates"):
                values, rates = reader.get_with_rates(WATER, time, lon, lat, want_rates=True)
            else:
                values = reader.get(WATER, time, lon, lat)
                rates = {n: np.zeros(lon.shape) for n in WATER}
            totals[0] += values[WATER[0]]
            totals[1] += values[WATER[1]]
            totals[2] += rates[WATER[0]]
            totals[3] += rates[WATER[1]]
            parts.append(reader)
        for k, name in enumerate(WATER):
            self.provenance[name] = (" + ".join(r.provenance.get(name, _file(r)) for r in parts)
                                     or "none (no ocean or tides input: still water)")
        return tuple(totals)


_WIND = ("eastward_wind", "northward_wind")
_NO_TIDES = (False, np.zeros((1, 1, 1)), 0.0, 0.0, 0.0, 0.0, 0.0, np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1))


@njit(cache=True)
def _wind_and_tides(alive, lon, lat, wind0, wind1, weight, inv_dt, wind_centre, w_lon0, w_inv_dlon, w_lat0,
                    w_inv_dlat, has_tides, constants, tide_centre, t_lon0, t_inv_dlon, t_lat0, t_inv_dlat,
                    cos_part, sin_part, rate_cos, rate_sin, out):
    """:meth:`Environment.wind_and_water`'s pass. For the k-th alive point: the wind by
    forecast.interpolate's bilinear-in-space, linear-in-time point kernel (as the
    gridded reader's sample), the tidal constants (4 nc fields: eastward Re, Im,
    northward Re, Im) by the same kernel at weight 0, then the harmonic sums of
    forecast.tides._harmonic_sums in the same order, each added to 0.0 as
    Environment.water_velocity adds the readers' parts to zeros. out (6, n_alive):
    wind east, north, water east, north, their time rates."""
    n_alive = out.shape[1]
    wind = np.empty((wind0.shape[0], n_alive))
    no_rates = np.empty((wind0.shape[0], 0))
    n_const = constants.shape[0] if has_tides else 0
    sampled = np.empty((n_const, n_alive))
    no_const_rates = np.empty((n_const, 0))
    k = 0
    for i in range(alive.shape[0]):
        if not alive[i]:
            continue
        _regular_point(wind0, wind1, weight, inv_dt, _wrap(lon[i], wind_centre), lat[i], w_lon0, w_inv_dlon,
                       w_lat0, w_inv_dlat, wind, no_rates, False, k)
        out[0, k] = wind[0, k]
        out[1, k] = wind[1, k]
        u = 0.0
        v = 0.0
        dudt = 0.0
        dvdt = 0.0
        if has_tides:
            _regular_point(constants, constants, 0.0, 0.0, _wrap(lon[i], tide_centre), lat[i], t_lon0, t_inv_dlon,
                           t_lat0, t_inv_dlat, sampled, no_const_rates, False, k)
            value, rate = harmonic_point(sampled, k, 0, cos_part, sin_part, rate_cos, rate_sin)
            u += value
            dudt += rate
            value, rate = harmonic_point(sampled, k, 1, cos_part, sin_part, rate_cos, rate_sin)
            v += value
            dvdt += rate
        out[2, k] = u
        out[3, k] = v
        out[4, k] = dudt
        out[5, k] = dvdt
        k += 1


def _covers(reader: Reader, t0, t1) -> bool:
    cov = reader.coverage
    if cov.time_start is None:
        return True
    return bool(cov.time_start <= t0 and cov.time_end >= t1)


def _serving(readers, start, end):
    """Readers that serve [start, end] when each time goes to the first reader covering
    it (sample's rule): those up to the first that covers the whole window, provided
    together they leave no gap; None when there is a gap."""
    used, covered_until = [], None
    for reader in readers:
        cov = reader.coverage
        if cov.time_start is None or (cov.time_start <= start and cov.time_end >= end):
            return used + [reader]
        if cov.time_end < start or cov.time_start > end:
            continue
        used.append(reader)
    intervals = sorted((r.coverage.time_start, r.coverage.time_end) for r in used)
    for first, last in intervals:
        if covered_until is None:
            if first > start:
                return None
            covered_until = last
        elif first <= covered_until:
            covered_until = max(covered_until, last)
    return used if used and covered_until is not None and covered_until >= end else None


def _var_name(reader, name):
    sources = getattr(reader, "sources", {})
    return sources[name].var_name if name in sources else name


def _file_range(reader: Reader):
    cov = reader.coverage
    axis = getattr(reader, "time_axis", None)
    return getattr(axis, "file_start", cov.time_start), getattr(axis, "file_end", cov.time_end)


def _gap_message(readers: list[Reader], t0, t1) -> str:
    ranges = [_file_range(r) for r in readers]
    if len(readers) == 1:
        covers = f"the file covers {format_time(ranges[0][0])} .. {format_time(ranges[0][1])}"
    else:
        covers = "the files cover " + ", ".join(f"{format_time(a)} .. {format_time(b)} ({_file(r)})"
                                                for r, (a, b) in zip(readers, ranges))
    return f"forcing does not cover the run: {covers}, the run needs {format_time(t0)} .. {format_time(t1)}"
