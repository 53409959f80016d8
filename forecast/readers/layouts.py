"""Product layouts (FORMATS.md) and their quirks.

Detection only labels the file and switches on the quirks; the generic reader does the
rest (coordinates, units, cropping):

- ``era5-cds``: new CDS netCDF (``valid_time`` seconds since 1970, latitude north to
  south, ``number``/``expver`` extra coordinates, standard_name often "unknown");
- ``era5-legacy``: int16 packed, ``time`` hours since 1900;
- ``cmems``: Copernicus Marine currents (uo/vo with depth) or sea ice (siconc/sithick);
- ``osisaf``: OSI SAF ice_conc on the polar-stereographic grid, 2-D lat/lon, with
  ``status_flag``: cells flagged land, lake, missing or land spill-over are masked;
- ``plain``: anything else with lat/lon.
"""
from __future__ import annotations

import numpy as np
import xarray as xr

_ERA5_NAMES = {"u10", "v10", "t2m", "d2m", "ssrd", "strd", "tcc", "msl", "sp", "tp"}
_CMEMS_NAMES = {"uo", "vo", "zos", "siconc", "sithick", "usi", "vsi", "thetao", "so"}
#: status-flag meanings (OSI SAF) whose cells are not usable sea-ice concentration
MASKED_FLAG_WORDS = ("land", "lake", "missing", "invalid", "no_data", "nodata", "spill", "pole", "unused")


def detect_layout(ds: xr.Dataset) -> str:
    names = set(map(str, ds.data_vars))
    text = " ".join(str(ds.attrs.get(k, "")) for k in ("title", "institution", "source", "product_id",
                                                         "Conventions", "references", "product_name"))
    if "ice_conc" in names or "Polar_Stereographic_Grid" in ds.variables or "OSI SAF" in text:
        return "osisaf"
    if names & _ERA5_NAMES:
        if "valid_time" in ds.dims:
            return "era5-cds"
        return "era5-legacy"
    if names & _CMEMS_NAMES or "Copernicus" in text or "CMEMS" in text or "Mercator" in text:
        return "cmems"
    return "plain"


#: CMEMS's hourly merged surface currents, which include the tides (FORMATS.md)
MERGED_CURRENTS_ID = "merged-uv"
#: variables only the merged-currents product has: its tidal and total parts
_MERGED_ONLY_NAMES = ("utide", "vtide", "utotal", "vtotal")


def tides_included(ds: xr.Dataset) -> str | None:
    """Why an ocean file already holds the tidal currents, or None: CMEMS's hourly merged
    surface currents (``cmems_mod_glo_phy_anfc_merged-uv_PT1H-i``), recognised by that id
    in a global attribute or by its tidal and total velocity variables."""
    for key, value in ds.attrs.items():
        if isinstance(value, str) and MERGED_CURRENTS_ID in value.lower():
            return f"its {key} '{value}' names CMEMS's hourly merged surface currents, which include the tides"
    found = [n for n in _MERGED_ONLY_NAMES if n in ds.variables]
    if found:
        return (f"it has {', '.join(found)}, the variables of CMEMS's hourly merged surface currents, which "
                "include the tides")
    return None


def status_flag_name(ds: xr.Dataset) -> str | None:
    for name in ("status_flag", "flag", "quality_flag"):
        if name in ds.data_vars:
            return name
    return None


def flagged_cells(flag_var: xr.DataArray, flag_values: np.ndarray) -> np.ndarray:
    """Boolean mask of cells whose status flag marks them unusable.

    With ``flag_masks``/``flag_meanings`` (bit fields, OSI SAF v3) a cell is flagged when
    any bit whose meaning names land, lake, missing data or spill-over is set; with
    ``flag_values``/``flag_meanings`` when its value is one of those; with neither,
    every non-zero flag is treated as unusable.
    """
    meanings = str(flag_var.attrs.get("flag_meanings", "")).split()
    values = np.asarray(flag_values)
    invalid = ~np.isfinite(values.astype(float))
    values = np.where(invalid, 0, values).astype(np.int64)
    bad = [any(w in m.lower() for w in MASKED_FLAG_WORDS) for m in meanings]
    if "flag_masks" in flag_var.attrs and len(meanings) == np.size(flag_var.attrs["flag_masks"]):
        masks = np.atleast_1d(flag_var.attrs["flag_masks"]).astype(np.int64)
        reject = int(np.bitwise_or.reduce(masks[np.array(bad, bool)])) if any(bad) else 0
        return invalid | ((values & reject) != 0)
    if "flag_values" in flag_var.attrs and len(meanings) == np.size(flag_var.attrs["flag_values"]):
        codes = np.atleast_1d(flag_var.attrs["flag_values"]).astype(np.int64)
        return invalid | np.isin(values, codes[np.array(bad, bool)])
    return invalid | (values != 0)
