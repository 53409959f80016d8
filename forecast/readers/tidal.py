"""The tides reader: a file of tidal-current harmonic constants, dims (constituent, lat,
lon) with ``u_amplitude``/``v_amplitude`` (m/s) and ``u_phase``/``v_phase`` (degrees,
Greenwich phase lag), served as eastward/northward sea-water velocity via forecast.tides.
"""
from __future__ import annotations

import numpy as np
import xarray as xr

from forecast.errors import InputError
from forecast.readers.base import Coverage, Reader
from forecast.readers.geometry import GridGeometry
from forecast.readers.units import UnitError, conversion
from forecast.tides import HarmonicCurrents, canonical_constituents

EAST = "eastward_sea_water_velocity"
NORTH = "northward_sea_water_velocity"
_REQUIRED = ("u_amplitude", "u_phase", "v_amplitude", "v_phase")
#: default amplitude below which a constituent is dropped, m/s (0.1 cm/s: well under
#: the 1-2 cm/s accuracy of regional tidal current atlases)
DEFAULT_MIN_AMPLITUDE = 1e-3


def _constituent_names(path, ds: xr.Dataset) -> list[str]:
    if "constituent" not in ds.variables:
        raise InputError(path, "no 'constituent' variable naming the constituents", variable="constituent")
    raw = np.atleast_1d(ds["constituent"].values)
    names = []
    for item in raw:
        if isinstance(item, bytes):
            item = item.decode("ascii", "replace")
        elif isinstance(item, np.ndarray):
            item = b"".join(item.astype("S1")).decode("ascii", "replace")
        names.append(str(item).strip().strip("\x00").lower())
    return names


def _phase_radians_factor(path, var: xr.DataArray) -> float:
    units = str(var.attrs.get("units", "degrees")).lower()
    if units in ("degree", "degrees", "deg", "degrees_east", "degree_east", "°"):
        return 1.0
    if units in ("radian", "radians", "rad"):
        return 180.0 / np.pi
    raise InputError(path, f"phase units '{units}' are neither degrees nor radians", variable=var.name)


class TidalReader(Reader):
    """Tidal currents at points and times; time-independent coverage."""

    def __init__(self, path, ds: xr.Dataset, geometry: GridGeometry,
                 min_amplitude: float = DEFAULT_MIN_AMPLITUDE):
        super().__init__()
        self.path = str(path)
        self.name = f"tides:{self.path}"
        self.role = "tides"
        self.layout = "tides"
        self.geometry = geometry
        missing = [v for v in _REQUIRED if v not in ds.data_vars]
        if missing:
            raise InputError(self.path, f"missing tidal variables {missing}; found {sorted(map(str, ds.data_vars))}",
                             variable=missing[0])
        names = _constituent_names(self.path, ds)
        try:
            canonical = canonical_constituents(names)
        except ValueError as exc:
            raise InputError(self.path, str(exc), variable="constituent") from None
        arrays = {}
        for var_name in _REQUIRED:
            var = ds[var_name]
            if "constituent" not in var.dims:
                raise InputError(self.path, f"dimensions {var.dims} lack 'constituent'", variable=var_name)
            select = {d: s for d, s in geometry.select.items() if d in var.dims}
            try:
                values = np.asarray(var.isel(select).transpose("constituent", *geometry.dims).values, float)
            except (OSError, RuntimeError, ValueError) as exc:
                raise InputError(self.path, f"cannot read the data (truncated or corrupt file?): {exc}",
                                 variable=var_name) from None
            values = geometry.orient(values, ("constituent",) + geometry.dims)
            if var_name.endswith("amplitude"):
                try:
                    conv = conversion(var.attrs.get("units"), "m s-1")
                except UnitError as exc:
                    raise InputError(self.path, str(exc), variable=var_name) from None
                values = values * conv.scale
            else:
                values = values * _phase_radians_factor(self.path, var)
            arrays[var_name] = values
        harmonics = HarmonicCurrents.from_amplitude_phase(
            canonical, arrays["u_amplitude"], arrays["u_phase"], arrays["v_amplitude"], arrays["v_phase"])
        harmonics = HarmonicCurrents(harmonics.constituents, self._fill(harmonics.eastward),
                                     self._fill(harmonics.northward))
        peaks = harmonics.amplitudes()
        kept = [c for c in harmonics.constituents if peaks[c] >= min_amplitude]
        self.dropped = {c: peaks[c] for c in harmonics.constituents if peaks[c] < min_amplitude}
        if not kept:
            raise InputError(self.path, f"every constituent is below {min_amplitude} m/s inside the box: {peaks}",
                             variable="u_amplitude")
        self.harmonics = harmonics.keep(kept)
        note = f"{self.path}: harmonic constants {','.join(kept)} (pyTMD nodal corrections, GOT convention)"
        if self.dropped:
            note += f"; dropped below {min_amplitude} m/s: {','.join(self.dropped)}"
        self.provenance = {EAST: note.replace("harmonic", "u harmonic", 1),
                           NORTH: note.replace("harmonic", "v harmonic", 1)}

    def _fill(self, constants: np.ndarray) -> np.ndarray:
        """Nearest-valid fill of land (NaN) cells, per constituent."""
        out = np.empty_like(constants)
        for k in range(constants.shape[0]):
            real = self.geometry.fill_invalid(np.where(np.isfinite(constants[k]), constants[k].real, np.nan))
            imag = self.geometry.fill_invalid(np.where(np.isfinite(constants[k]), constants[k].imag, np.nan))
            if not np.isfinite(real).all():
                raise InputError(self.path, "no valid harmonic constants inside the box", variable="u_amplitude")
            out[k] = real + 1j * imag
        return out

    @property
    def variables(self):
        return (EAST, NORTH)

    @property
    def coverage(self):
        lon, lat = self.geometry.lon2d, self.geometry.lat2d
        return Coverage(float(lon.min()), float(lat.min()), float(lon.max()), float(lat.max()), None, None)

    def get_with_rates(self, names, time, lon, lat, want_rates=True):
        names = tuple(names)
        unknown = [n for n in names if n not in (EAST, NORTH)]
        if unknown:
            raise InputError(self.path, f"has no {unknown}; tides serve {[EAST, NORTH]}")
        u, v, dudt, dvdt = self.harmonics.sample(np.datetime64(time, "ns"), self.geometry, lon, lat)
        out = {EAST: u, NORTH: v}
        rates = {EAST: dudt, NORTH: dvdt}
        return {n: out[n] for n in names}, {n: rates[n] for n in names} if want_rates else {}

    def get(self, names, time, lon, lat):
        return self.get_with_rates(names, time, lon, lat, want_rates=False)[0]
