"""The gridded reader: one NetCDF file of (time,) y, x fields, opened lazily, cropped to
the scene box and time window before any data is read, sampled bilinearly in space
and linearly in time.

When the run's time window of a variable (cropped to the box, in the float64 it is
decoded to) fits ``WINDOW_BUDGET_BYTES`` together with the variables already held, the
whole window is read in one call the first time the variable is needed and each slice is
then taken from memory: one netCDF/HDF5 read per variable instead of one per hourly
slice (each costs about 1.2 ms through xarray). Otherwise (a big scene) slices are read
one at a time as before. Either way the values are the same, element for element: the
decoding (mask, scale, offset) is elementwise.

Only the two processed time slices that bracket the requested time are held, per
variable; a run that steps forward processes each slice of each variable once.
"""
from __future__ import annotations

import numpy as np
import xarray as xr

from forecast.errors import InputError
from forecast.readers.base import Coverage, Reader
from forecast.readers.geometry import GridGeometry
from forecast.readers.layouts import flagged_cells
from forecast.readers.names import VARIABLES
from forecast.readers.timeaxis import TimeAxis, format_time
from forecast.readers.variables import VariableSource

#: bytes of decoded (float64) data a reader may hold as whole time windows; the seed
#: case's atmosphere file holds 97 slices of 7 variables on a 9 x 11 box, 0.54 MB;
#: a 256 MiB budget keeps a four-day hourly window of a few variables on a ~250 x 250
#: box in memory and leaves bigger scenes on the per-slice path
WINDOW_BUDGET_BYTES = 256 * 2 ** 20

#: fractions (canonical unit 1) may exceed [0, 1] by this much from packing round-off
_FRACTION_SLACK = 1e-3
#: ERA5's accumulation period (ECMWF, ERA5 documentation: hourly accumulations end at the
#: record's validity time), s
ERA5_ACCUMULATION_S = 3600.0


class GriddedReader(Reader):
    """A cropped, lazily read NetCDF file; see the module docstring.

    Parameters: path, the open (lazy) dataset, role, layout label, the cropped grid, the
    cropped time axis (None for time-independent files), the variable sources by
    standard name, the status-flag variable name (OSI SAF) or None, and the byte budget
    for whole time windows held in memory (default ``WINDOW_BUDGET_BYTES``; 0 reads
    every slice on its own).
    """

    def __init__(self, path: str, ds: xr.Dataset, role: str, layout: str, geometry: GridGeometry,
                 time_axis: TimeAxis | None, sources: dict[str, VariableSource], flag_name: str | None = None,
                 window_budget: int = WINDOW_BUDGET_BYTES):
        super().__init__()
        self.path = str(path)
        self.name = f"{layout}:{self.path}"
        self.role = role
        self.layout = layout
        self.geometry = geometry
        self.time_axis = time_axis
        self.sources = sources
        self.flag_name = flag_name
        self._ds = ds
        self._slices: dict[tuple[str, int], np.ndarray] = {}
        self._stacks: dict[tuple[tuple[str, ...], int], np.ndarray] = {}
        self._flag_masks: dict[int, np.ndarray] = {}
        self._windows: dict[tuple, np.ndarray | None] = {}
        self._labels: dict[tuple[str, ...], str] = {}
        self._kept: set | None = None
        self.window_budget = int(window_budget)
        self.window_bytes = 0
        self.bytes_read = 0
        self._coverage = None
        self.provenance = {name: src.describe(self.path) for name, src in sources.items()}
        for src in sources.values():
            if src.conversion.per_step:
                try:
                    period = self._accumulation_step()
                except InputError:
                    # a window of one record: the run lies outside the file (the coverage
                    # check says so, naming the file's range), or the file has one step
                    # (refused when a value is read)
                    self.provenance[src.standard_name] += " over the file's time step"
                else:
                    self.provenance[src.standard_name] += f" over {period:g} s"
                    if self.layout.startswith("era5") and self.time_axis is not None and self.time_axis.times.size > 1:
                        spacing = float(np.diff(self.time_axis.times.astype("int64")).min())
                        if spacing != period:
                            self.provenance[src.standard_name] += f" (ERA5's period; records every {spacing:g} s)"

    # -- the Reader interface -------------------------------------------------------
    @property
    def variables(self):
        return tuple(self.sources)

    @property
    def coverage(self):
        if self._coverage is None:
            lon, lat = self.geometry.lon2d, self.geometry.lat2d
            start = end = None
            if self.time_axis is not None:
                start, end = self.time_axis.start, self.time_axis.end
            self._coverage = Coverage(float(lon.min()), float(lat.min()), float(lon.max()), float(lat.max()),
                                      start, end)
        return self._coverage

    def get(self, names, time, lon, lat):
        values, _ = self.get_with_rates(names, time, lon, lat, want_rates=False)
        return values

    def get_with_rates(self, names, time, lon, lat, want_rates=True):
        """Values and time rates (units per second) of ``names`` at ``time`` and points."""
        names = tuple(names)
        self._check_names(names)
        lower, upper, weight, inv_dt = self._bracket(time, names)
        self._retain({lower, upper})
        stack0, stack1 = self._stack(names, lower), self._stack(names, upper)
        shape = np.shape(lon)
        values, rates = self.geometry.sample(stack0, stack1, weight, inv_dt, lon, lat, want_rates)
        out = {n: values[k].reshape(shape) for k, n in enumerate(names)}
        out_rates = {n: rates[k].reshape(shape) for k, n in enumerate(names)} if want_rates else {}
        return out, out_rates

    def close(self) -> None:
        self._ds.close()
        self._slices.clear()
        self._stacks.clear()
        self._windows.clear()

    # -- slices -----------------------------------------------------------------------
    def _check_names(self, names):
        unknown = [n for n in names if n not in self.sources]
        if unknown:
            raise InputError(self.path, f"has no {unknown}; this reader serves {list(self.sources)}")

    def _bracket(self, time, names):
        if self.time_axis is None:
            return 0, 0, 0.0, 0.0
        label = self._labels.get(names)
        if label is None:
            label = self._labels[names] = ", ".join(self.sources[n].var_name for n in names)
        return self.time_axis.bracket(time, variable=label)

    def _stack(self, names, position):
        key = (names, position)
        stack = self._stacks.get(key)
        if stack is None:
            stack = np.ascontiguousarray(np.stack([self.filled_slice(n, position) for n in names]))
            self._stacks[key] = stack
        return stack

    def _retain(self, keep):
        """Drop cached slices other than the bracketing ones (once per new bracket)."""
        if keep == self._kept:
            return
        self._kept = keep
        self._stacks = {k: v for k, v in self._stacks.items() if k[1] in keep}
        self._slices = {k: v for k, v in self._slices.items() if k[1] in keep}

    def filled_slice(self, name: str, position: int) -> np.ndarray:
        """Slice in canonical units with NaN (land, flagged) cells filled from the
        nearest valid cell."""
        key = (name, position)
        if key not in self._slices:
            raw = self.raw_slice(name, position)
            valid = np.isfinite(raw)
            when = "" if self.time_axis is None else f" at {format_time(self.time_axis.times[position])}"
            if not valid.any():
                raise InputError(self.path, f"no valid values inside the box{when}",
                                 variable=self.sources[name].var_name)
            if self.role == "atmosphere" and not valid.all():
                # an atmosphere product has no land mask: a missing value over the box is
                # missing data, and filling it from a neighbour would invent the forcing
                # (currents and ice are missing on land, and filled there)
                k = np.flatnonzero(~valid.ravel())[0]
                raise InputError(self.path, f"{int((~valid).sum())} missing values in the box (with its margin){when}, the first at "
                                 f"{self.geometry.lon2d.ravel()[k]:.3f}E {self.geometry.lat2d.ravel()[k]:.3f}N",
                                 variable=self.sources[name].var_name)
            self._slices[key] = self.geometry.fill_invalid(raw)
        return self._slices[key]

    def raw_slice(self, name: str, position: int) -> np.ndarray:
        """One time slice of one variable, cropped, in canonical units, NaN where
        missing or flagged (float64, (ny, nx), increasing lon and lat)."""
        source = self.sources[name]
        array = self._read(source.var_name, position, source.extra_select, source.combine_dim)
        if source.valid_range is not None:
            low, high = source.valid_range
            array = np.where((array >= low) & (array <= high), array, np.nan)
        conv = source.conversion
        array = array * conv.scale + conv.offset
        if conv.per_step:
            array = array / self._accumulation_step()
        if self.flag_name is not None:
            array = np.where(self._flagged(position), np.nan, array)
        self._check_range(source, array)
        return array

    def _check_range(self, source: VariableSource, array: np.ndarray):
        """Fractions must lie in 0..1 (a percent field labelled '1' would not), and every
        variable within its plausible bounds (an undeclared fill value would not)."""
        finite = array[np.isfinite(array)]
        if not finite.size:
            return
        spec = VARIABLES[source.standard_name]
        low, high = float(finite.min()), float(finite.max())
        if spec.canonical_units == "1" and (high > 1.0 + _FRACTION_SLACK or low < -_FRACTION_SLACK):
            raise InputError(self.path, f"values {low:g}..{high:g} are not a fraction 0..1 "
                             f"(units '{source.units}'; percent needs units '%')", variable=source.var_name)
        if low < spec.plausible[0] or high > spec.plausible[1]:
            raise InputError(self.path, f"values {low:g}..{high:g} {spec.canonical_units} are outside the plausible "
                             f"{spec.plausible[0]:g}..{spec.plausible[1]:g} for {spec.standard_name} "
                             f"(an undeclared fill value, or wrong units '{source.units}'?)", variable=source.var_name)

    def _flagged(self, position):
        """Cells the status flag marks unusable at this time slice (cached)."""
        if position not in self._flag_masks:
            flag = self._ds[self.flag_name]
            values = self._read(self.flag_name, position, {d: 0 for d in flag.dims
                                                           if d not in self.geometry.dims
                                                           and (self.time_axis is None or d != self.time_axis.name)},
                                None)
            recent = {p: m for p, m in self._flag_masks.items() if abs(p - position) <= 1}
            self._flag_masks = {**recent, position: flagged_cells(flag, values)}
        return self._flag_masks[position]

    def _accumulation_step(self) -> float:
        """Seconds over which an accumulated variable (J m-2) is summed.

        ERA5 (both netCDF layouts) accumulates over the hour ending at each record's time,
        whatever sampling the user downloaded: records every 3 h still hold 1-h sums, so
        dividing by the file's spacing would give a third of the flux. Other products
        accumulate over their own (uniform) step."""
        if self.time_axis is None:
            raise InputError(self.path, "accumulated variable without a time axis")
        if self.layout.startswith("era5"):
            return ERA5_ACCUMULATION_S
        return self.time_axis.step_seconds()

    def _read(self, var_name, position, extra_select, combine_dim) -> np.ndarray:
        """One cropped time slice of a variable: from the variable's window in memory
        when it fits the budget, else read on its own."""
        window = self._window(var_name, extra_select, combine_dim)
        if window is not None:
            array = window[position]
        else:
            select = {}
            if self.time_axis is not None and self.time_axis.name in self._ds[var_name].dims:
                select[self.time_axis.name] = int(self.time_axis.indices[position])
            array = self._read_select(var_name, select, extra_select, combine_dim)
        if combine_dim:
            finite = np.isfinite(array)
            first = np.argmax(finite, axis=0)
            array = np.take_along_axis(array, first[None], axis=0)[0]
        return self.geometry.orient(array, self.geometry.dims)

    def _window(self, var_name, extra_select, combine_dim) -> np.ndarray | None:
        """The variable's whole time window, (time, [combine], y, x) float64, read once;
        None for a variable without time, or one that does not fit the budget."""
        key = (var_name, tuple(sorted(extra_select.items())), combine_dim)
        if key in self._windows:
            return self._windows[key]
        var = self._ds[var_name]
        window = None
        axis = self.time_axis
        if axis is not None and axis.name in var.dims and axis.indices.size > 1:
            indices = axis.indices
            contiguous = bool(np.all(np.diff(indices) == 1))
            size = 8 * indices.size * self._slice_elements(var, extra_select)
            if contiguous and self.window_bytes + size <= self.window_budget:
                time_select = {axis.name: slice(int(indices[0]), int(indices[-1]) + 1)}
                window = self._read_select(var_name, time_select, extra_select, combine_dim, leading=axis.name)
                self.window_bytes += window.nbytes
        self._windows[key] = window
        return window

    def _slice_elements(self, var, extra_select) -> int:
        """Elements of one cropped time slice of ``var``."""
        count = 1
        for dim in var.dims:
            if dim == self.time_axis.name or dim in extra_select:
                continue
            indexer = self.geometry.select.get(dim)
            if isinstance(indexer, slice):
                count *= len(range(*indexer.indices(var.sizes[dim])))
            elif indexer is not None:
                count *= len(indexer)
            else:
                count *= var.sizes[dim]
        return count

    def _read_select(self, var_name, time_select, extra_select, combine_dim, leading=None) -> np.ndarray:
        """Read the cropped variable at ``time_select`` as float64, dimensions ordered
        ([leading], [combine_dim], y, x) (the only place data is read)."""
        var = self._ds[var_name]
        select = {d: s for d, s in self.geometry.select.items() if d in var.dims}
        select.update(time_select)
        select.update(extra_select)
        try:
            part = var.isel(select)
            order = ((leading,) if leading else ()) + ((combine_dim,) if combine_dim else ()) + self.geometry.dims
            part = part.transpose(*order)
            array = np.asarray(part.values, dtype=np.float64)
        except (OSError, RuntimeError, ValueError, IndexError) as exc:
            raise InputError(self.path, f"cannot read the data (truncated or corrupt file?): {exc}",
                             variable=var_name) from None
        self.bytes_read += array.size * var.dtype.itemsize
        return array
