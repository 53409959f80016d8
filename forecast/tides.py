"""Tidal currents from harmonic constants, with nodal corrections from pyTMD.

For each velocity component and constituent c with amplitude ``A_c`` (m/s) and
Greenwich phase lag ``g_c`` (degrees):

    U(t) = sum_c f_c(t) A_c cos(V_c(t) + u_c(t) - g_c)                       (1)
    dU/dt = -sum_c f_c(t) A_c omega_c sin(V_c(t) + u_c(t) - g_c)              (2)

``V_c`` is the Greenwich equilibrium argument, ``f_c``/``u_c`` the nodal modulation
factor and angle (Doodson 1941; Schureman 1958; Pugh and Woodworth 2014, eq. 4.23),
computed by ``pyTMD.constituents.arguments`` with ``corrections="GOT"``, the variant
whose phase reference is the Greenwich phase lag (pyTMD's default "OTIS" is not).
``omega_c`` (rad/s) is the constituent's angular speed (pyTMD.constituents.frequency).
Equation (2) treats f and u as constant: they change over the 18.6-year nodal cycle,
so their rate is below 1e-8 of the tidal rate.

pyTMD evaluates ``R_c(t) = f_c exp(i (V_c + u_c))`` on whole UTC hours, for a block of
REFERENCE_BLOCK hours aligned to multiples of the block in one call (a call costs 2-3 ms
whatever its length, most of it reading pyTMD's coefficient table, so the seed case's 97
hours take one or two calls instead of 97; pyTMD's arguments are elementwise in time
apart from a 7-term dot product per time, and a block gives the same values to the last
bit as one call per hour: tests/forecast/test_tides.py).

What pyTMD gives (the canonical constituent names, their angular speeds and the blocks
of ``R_c``) is kept on disk in the cache folder (``$ICEDRIFT_CACHE_DIR``, else
``~/.cache/icedrift``, under ``tides/``), keyed by pyTMD's version, the corrections
variant, the hour and block lengths and the constituents, because importing pyTMD costs 0.6-0.8 s of a run (it
pulls in timescale's Earth-orientation tables, pint and scipy.interpolate); a run that
finds its tables there does not import pyTMD. The tables are pyTMD's own float64
values, stored without conversion (npz), so a run gives the same numbers with or
without them; a file that cannot be read or does not hold arrays of the expected names
and shapes (truncated, corrupt, written by other code) is recomputed with pyTMD and
rewritten, with a warning naming it.

Between whole hours the fast rotation is exact and the slow nodal part is interpolated
linearly: ``R(t) = [S_a + w (S_b - S_a)] exp(i omega (t - t_a))`` with ``S_a = R(t_a)``,
``S_b = R(t_b) exp(-i omega (t_b - t_a))`` and ``w = (t - t_a) / (t_b - t_a)``. The
nodal part drifts by at most 1.2e-5 rad an hour (K2, u = -17.7 deg sin N), so the
interpolation error is of order 1e-10.

Using complex constants ``Z_c = A_c exp(-i g_c)``, (1) is ``Re(sum_c f_c Z_c exp(i(V_c+u_c)))``,
which is what ``pyTMD.predict.time_series`` evaluates.

Where the currents are evaluated: at the particles (:meth:`HarmonicCurrents.at_points`).
The real and imaginary parts of every ``Z_c`` are interpolated bilinearly to the points
(4 fields per constituent, one sampling call), then (1) and (2) are summed there:

    U_k = sum_c [Re(R_c) Re(Z_c,k) - Im(R_c) Im(Z_c,k)]
    dU_k/dt = sum_c omega_c [-Im(R_c) Re(Z_c,k) - Re(R_c) Im(Z_c,k)]

Bilinear interpolation and the constituent sum are both linear, so this equals summing
on the whole harmonic grid first and interpolating the two velocity and two rate fields
(:meth:`HarmonicCurrents.on_grid_at_points`) to rounding. The point path costs
``O(n_points x n_constituents)`` a call, the grid path ``O(n_grid x n_constituents)``
plus ``O(n_points)``; :meth:`HarmonicCurrents.sample` takes the point path when there
are no more points than grid cells (the seed case: 49 particles on 37 x 49 cells) and
the grid path otherwise (the Bohai scene: 54,701 particles on 51 x 61 cells), where the
grid sum is shared by every particle (docs/bench/pipeline.md measures both).
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import zipfile
from dataclasses import dataclass, field
from importlib import metadata

import numpy as np
from numba import njit

log = logging.getLogger("forecast.tides")

#: Modified Julian Day of the Unix epoch 1970-01-01T00:00:00
_MJD_UNIX = 40587.0
#: pyTMD's corrections variant that matches Greenwich phase lags
CORRECTIONS = "GOT"
#: seconds between evaluations of the nodal arguments by pyTMD
REFERENCE_INTERVAL_S = 3600
#: whole hours of nodal arguments computed per pyTMD call (a 96-h run and its margins
#: take one call; the block is 128 x 3 x nconstituent floats)
REFERENCE_BLOCK = 128


def _pytmd_constituents():
    """pyTMD.constituents, imported on first use: importing pyTMD takes seconds, and
    runs without a tides file should not pay for it.

    pyTMD makes its cache folder when imported (``$PYTMD_CACHE_DIR``, else the user's cache
    under $HOME). Unless PYTMD_CACHE_DIR is set it is put inside icedrift's own cache folder
    (``$ICEDRIFT_CACHE_DIR``), so a service account whose home cannot be written runs tides
    where its other caches go; a folder that still cannot be made is a UserError naming the
    variables, not a traceback from inside the import."""
    from forecast.coast.cache import _cache_dir
    from forecast.errors import UserError

    os.environ.setdefault("PYTMD_CACHE_DIR", str(_cache_dir(None) / "pytmd"))
    try:
        import pyTMD.constituents
    except OSError as exc:
        raise UserError(f"pyTMD cannot make its cache folder {os.environ['PYTMD_CACHE_DIR']} "
                        f"({exc.strerror or exc}): set ICEDRIFT_CACHE_DIR (or PYTMD_CACHE_DIR) to a "
                        "folder this user can write") from None
    return pyTMD.constituents


def modified_julian_day(times) -> np.ndarray:
    """MJD (days) of datetime64 times (UTC)."""
    seconds = np.atleast_1d(np.asarray(times, dtype="datetime64[ns]")).astype("int64") / 1e9
    return _MJD_UNIX + seconds / 86400.0


def parse_constituent(name: str) -> str:
    """pyTMD's canonical name of a constituent ('m2', 'k1', ...); ValueError when unknown
    (pyTMD's parser takes the longest known name inside the string, so the result must
    also be the whole name)."""
    text = str(name).strip().lower()
    parsed = _pytmd_constituents()._parse_name(text)
    if parsed != text:
        raise ValueError(f"unknown tidal constituent '{name}'")
    angular_speeds([parsed])
    return parsed


def canonical_constituents(names) -> tuple[str, ...]:
    """:func:`parse_constituent` of each name, from the on-disk tables when they hold
    this list (module docstring); ValueError naming the first unknown constituent."""
    names = [str(n) for n in names]
    table = _tables("names", names, lambda: {"names": np.array([parse_constituent(n) for n in names], dtype=str)},
                    {"names": (len(names),)})
    return tuple(str(n) for n in table["names"])


def nodal_arguments(times, constituents) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(f, u in radians, V in radians), each (ntime, nconstituent), at ``times``."""
    u, f, greenwich_degrees = _pytmd_constituents().arguments(
        modified_julian_day(times), list(constituents), corrections=CORRECTIONS)
    return np.atleast_2d(f), np.atleast_2d(u), np.radians(np.atleast_2d(greenwich_degrees))


def angular_speeds(constituents) -> np.ndarray:
    """Angular speed omega_c (rad/s) of each constituent."""
    return np.asarray(_pytmd_constituents().frequency(list(constituents), corrections=CORRECTIONS), float)


def reference_block(constituents, block: int) -> np.ndarray:
    """R_c = f_c exp(i (V_c + u_c)), complex (REFERENCE_BLOCK, nconstituent), at the whole
    hours ``block * REFERENCE_BLOCK + k`` (hours since 1970, k = 0 .. REFERENCE_BLOCK - 1),
    from the on-disk tables when they hold it (module docstring)."""

    def compute():
        slots = block * REFERENCE_BLOCK + np.arange(REFERENCE_BLOCK, dtype=np.int64)
        f, u, greenwich = nodal_arguments((slots * REFERENCE_INTERVAL_S).astype("datetime64[s]"), constituents)
        return {"rotor": f * np.exp(1j * (greenwich + u))}

    return _tables("rotor", [list(constituents), int(block)], compute,
                   {"rotor": (REFERENCE_BLOCK, len(constituents))})["rotor"]


def cached_angular_speeds(constituents) -> np.ndarray:
    """:func:`angular_speeds`, from the on-disk tables when they hold these constituents."""
    return _tables("omega", list(constituents), lambda: {"omega": angular_speeds(constituents)},
                   {"omega": (len(constituents),)})["omega"]


#: tables read or computed in this process, by file name
_TABLES: dict[str, dict[str, np.ndarray]] = {}


def _tables(kind: str, key, compute, shapes: dict[str, tuple]) -> dict[str, np.ndarray]:
    """The arrays of table ``kind`` for ``key`` (JSON-serialisable): from this process,
    else from ``<cache>/tides/<kind>-<digest>.npz`` when it holds arrays of exactly the
    names and ``shapes`` expected, else ``compute()`` (which calls pyTMD), written there
    atomically. The digest covers pyTMD's version, CORRECTIONS, REFERENCE_INTERVAL_S and
    REFERENCE_BLOCK (what a block index and its rows mean)."""
    from forecast.coast.cache import _cache_dir, _save_npz

    try:
        version = metadata.version("pyTMD")
    except metadata.PackageNotFoundError:
        version = "not installed"
    text = json.dumps([kind, version, CORRECTIONS, REFERENCE_INTERVAL_S, REFERENCE_BLOCK, key])
    name = f"{kind}-{hashlib.sha256(text.encode()).hexdigest()[:32]}.npz"
    if name in _TABLES:
        return _TABLES[name]
    path = _cache_dir(None) / "tides" / name
    arrays = None
    if path.is_file():
        try:
            with np.load(path) as npz:
                arrays = {k: npz[k] for k in npz.files}
            found = {k: v.shape for k, v in arrays.items()}
            if found != shapes:
                raise ValueError(f"holds {found}, expected {shapes}")
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
            log.warning("recomputing with pyTMD the unreadable tidal table %s: %s", path, exc)
            arrays = None
    if arrays is None:
        arrays = compute()
        _save_npz(path, arrays)
    _TABLES[name] = arrays
    return arrays


@dataclass
class HarmonicCurrents:
    """Complex harmonic constants of eastward and northward current on a grid.

    constituents: pyTMD names; eastward, northward: complex (nconstituent, ny, nx),
    ``A exp(-i g)`` with A in m/s and g the Greenwich phase lag.
    """

    constituents: tuple[str, ...]
    eastward: np.ndarray
    northward: np.ndarray
    omega: np.ndarray = field(init=False)
    _block_start: int | None = field(init=False, default=None, repr=False)
    _block: np.ndarray | None = field(init=False, default=None, repr=False)
    _stack: np.ndarray | None = field(init=False, default=None, repr=False)
    _grid_cache: tuple = field(init=False, default=(None, None), repr=False)
    _hour_turn: np.ndarray = field(init=False, repr=False)
    _i_omega: np.ndarray = field(init=False, repr=False)
    #: (slot, R(t_a), R(t_b) exp(-i omega 3600 s) - R(t_a)) of the hour last interpolated in
    _segment: tuple | None = field(init=False, default=None, repr=False)

    def __post_init__(self):
        self.omega = cached_angular_speeds(self.constituents)
        self._hour_turn = np.exp(-1j * self.omega * REFERENCE_INTERVAL_S)
        self._i_omega = 1j * self.omega

    def _reference(self, slot: int) -> np.ndarray:
        """R_c at the whole-hour slot (seconds since 1970 / REFERENCE_INTERVAL_S), from the
        block of REFERENCE_BLOCK hours that holds it (:func:`reference_block`)."""
        start = self._block_start
        if start is None or not start <= slot < start + REFERENCE_BLOCK:
            block = slot // REFERENCE_BLOCK
            self._block = reference_block(self.constituents, block)
            self._block_start = start = block * REFERENCE_BLOCK
        return self._block[slot - start]

    def _rotor(self, time) -> np.ndarray:
        """f exp(i (V + u)) per constituent at ``time`` (see the module docstring)."""
        when = time if isinstance(time, np.datetime64) else np.atleast_1d(time)[0]
        seconds = np.datetime64(when, "ns").astype("int64") * 1e-9
        slot = int(np.floor(seconds / REFERENCE_INTERVAL_S))
        offset = seconds - slot * REFERENCE_INTERVAL_S
        if offset == 0.0:
            return self._reference(slot)
        kept = self._segment
        if kept is None or kept[0] != slot:
            start = self._reference(slot)
            end = self._reference(slot + 1) * self._hour_turn
            kept = self._segment = (slot, start, end - start)
        weight = offset / REFERENCE_INTERVAL_S
        return (kept[1] + weight * kept[2]) * np.exp(self._i_omega * offset)

    @classmethod
    def from_amplitude_phase(cls, constituents, u_amplitude, u_phase_deg, v_amplitude, v_phase_deg):
        """From amplitudes (m/s) and Greenwich phase lags (degrees)."""
        return cls(tuple(constituents),
                   np.asarray(u_amplitude) * np.exp(-1j * np.radians(u_phase_deg)),
                   np.asarray(v_amplitude) * np.exp(-1j * np.radians(v_phase_deg)))

    def currents(self, time):
        """Eastward and northward current (m/s) and their time rates (m/s2) on the grid
        at one time: equations (1) and (2)."""
        rotor = self._rotor(time)                                       # (nconstituent,)
        rate_rotor = 1j * self.omega * rotor
        results = []
        # an explicit sum over the few constituents: BLAS (tensordot) would start its
        # thread pool for a product of a few thousand terms
        for constants in (self.eastward, self.northward):
            results.append((rotor[:, None, None] * constants).real.sum(axis=0))
            results.append((rate_rotor[:, None, None] * constants).real.sum(axis=0))
        u_east, dudt, v_north, dvdt = results
        return u_east, v_north, dudt, dvdt

    def real_stack(self) -> np.ndarray:
        """(4 nconstituent, ny, nx) float64: Re and Im of the eastward constants, then of
        the northward ones (constituent order), contiguous for the sampling kernels."""
        if self._stack is None:
            self._stack = np.ascontiguousarray(np.concatenate(
                [self.eastward.real, self.eastward.imag, self.northward.real, self.northward.imag]), dtype=np.float64)
        return self._stack

    def at_points(self, time, geometry, lon, lat):
        """Eastward and northward current (m/s) and their rates (m/s2) at points (lon, lat
        in degrees, any shape) at one time: the constants interpolated by
        ``geometry.sample`` (forecast.readers.geometry.GridGeometry), then (1) and (2)
        summed per point (module docstring). Returns (u_east, v_north, du/dt, dv/dt)."""
        shape = np.shape(lon)
        stack = self.real_stack()
        sampled, _ = geometry.sample(stack, stack, 0.0, 0.0, lon, lat, False)
        rotor = self._rotor(time)
        cos_part, sin_part = rotor.real.copy(), rotor.imag.copy()
        rate_cos, rate_sin = self.omega * rotor.imag, self.omega * rotor.real
        if sampled.shape[1] == 1:
            # numpy sums a single column pairwise (8 or more constituents); keep its order
            out = _numpy_sums(sampled, cos_part, sin_part, rate_cos, rate_sin)
        else:
            out = np.empty((4, sampled.shape[1]))
            _harmonic_sums(sampled, cos_part, sin_part, rate_cos, rate_sin, out)
        return tuple(out[k].reshape(shape) for k in range(4))

    def on_grid_at_points(self, time, geometry, lon, lat):
        """As :meth:`at_points`, by summing (1) and (2) on the whole grid (cached for the
        last time) and interpolating the four resulting fields to the points."""
        key = np.datetime64(np.atleast_1d(time)[0], "ns")
        if self._grid_cache[0] != key:
            u, v, dudt, dvdt = self.currents(key)
            self._grid_cache = (key, np.ascontiguousarray(np.stack([u, v, dudt, dvdt])))
        fields = self._grid_cache[1]
        shape = np.shape(lon)
        sampled, _ = geometry.sample(fields, fields, 0.0, 0.0, lon, lat, False)
        return tuple(sampled[k].reshape(shape) for k in range(4))

    def sample(self, time, geometry, lon, lat):
        """(u_east, v_north, du/dt, dv/dt) at points by the cheaper path: at the points
        when there are no more of them than grid cells, else on the grid (module docstring)."""
        if np.size(lon) <= self.eastward[0].size:
            return self.at_points(time, geometry, lon, lat)
        return self.on_grid_at_points(time, geometry, lon, lat)

    def amplitudes(self) -> dict[str, float]:
        """Largest amplitude (m/s) of either component for each constituent."""
        peak = np.maximum(np.nanmax(np.abs(self.eastward), axis=(1, 2)), np.nanmax(np.abs(self.northward), axis=(1, 2)))
        return dict(zip(self.constituents, map(float, peak)))

    def keep(self, names) -> "HarmonicCurrents":
        index = [self.constituents.index(n) for n in names]
        return HarmonicCurrents(tuple(names), self.eastward[index], self.northward[index])


def _numpy_sums(sampled, cos_part, sin_part, rate_cos, rate_sin) -> np.ndarray:
    """:func:`_harmonic_sums` in numpy array operations, (4, n)."""
    nc = cos_part.size
    cos_part, sin_part, rate_cos, rate_sin = (a[:, None] for a in (cos_part, sin_part, rate_cos, rate_sin))
    out = []
    for offset in (0, 2 * nc):
        real, imag = sampled[offset:offset + nc], sampled[offset + nc:offset + 2 * nc]
        out.append((cos_part * real - sin_part * imag).sum(axis=0))
        out.append((-rate_cos * real - rate_sin * imag).sum(axis=0))
    u_east, dudt, v_north, dvdt = out
    return np.stack([u_east, v_north, dudt, dvdt])


@njit(cache=True)
def _harmonic_sums(sampled, cos_part, sin_part, rate_cos, rate_sin, out):
    """Sums (1) and (2) of the module docstring at each point, from the sampled constants
    ``sampled`` (4 nc, n: eastward real, imaginary, northward real, imaginary) and the
    rotor's parts (nc each). ``out`` (4, n) receives u_east, v_north, du/dt, dv/dt:

        u = sum_c (cos_c Re_c - sin_c Im_c),   du/dt = sum_c (-rate_cos_c Re_c - rate_sin_c Im_c)

    Each term is rounded as two products and a difference, and the constituents are
    summed in order, as numpy's ``(cos * re - sin * im).sum(axis=0)`` does, so the result
    is the same to the last bit for two or more points (tests/forecast/test_environment.py;
    numpy sums a single point's column pairwise, so that case takes :func:`_numpy_sums`)."""
    nc = cos_part.size
    n = sampled.shape[1]
    for component in range(2):
        for p in range(n):
            value, rate = harmonic_point(sampled, p, component, cos_part, sin_part, rate_cos, rate_sin)
            out[component, p] = value
            out[2 + component, p] = rate


@njit(cache=True, inline="always")
def harmonic_point(sampled, p, component, cos_part, sin_part, rate_cos, rate_sin):
    """(value, time rate) of one velocity component (0 east, 1 north) at point ``p`` of
    :func:`_harmonic_sums`, its constituents summed in order."""
    nc = cos_part.size
    base = 2 * nc * component
    value = cos_part[0] * sampled[base, p] - sin_part[0] * sampled[base + nc, p]
    rate = -rate_cos[0] * sampled[base, p] - rate_sin[0] * sampled[base + nc, p]
    for c in range(1, nc):
        re = sampled[base + c, p]
        im = sampled[base + nc + c, p]
        value = value + (cos_part[c] * re - sin_part[c] * im)
        rate = rate + (-rate_cos[c] * re - rate_sin[c] * im)
    return value, rate
