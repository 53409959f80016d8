"""Variable attributes of every product, in one table (CF standard names and units).

Both NetCDF writers take their variable metadata from :data:`VARIABLES`, so a
name, unit or standard_name is written the same way in fields.nc, particles.nc and
the checkpoint. valid_min and valid_max are of the variable's own type (CF 2.5.1 and
Appendix A: a float64 bound on a float32 variable is an error for cf-checker).
"""
from __future__ import annotations

import numpy as np

FILL_FLOAT32 = np.float32(9.96921e36)  # the netCDF default fill for float32
FILL_FLOAT64 = 9.969209968386869e36     # the netCDF default fill for float64

#: product variable -> (dtype, attributes)
VARIABLES: dict[str, tuple[str, dict[str, str]]] = {
    "siconc": ("f4", {"standard_name": "sea_ice_area_fraction", "long_name": "sea-ice concentration",
                      "units": "1", "valid_min": np.float32(0.0), "valid_max": np.float32(1.0)}),
    # As CMIP6 SImon: both are sea_ice_thickness, told apart by cell_methods.
    "sithick": ("f4", {"standard_name": "sea_ice_thickness", "long_name": "floe thickness where there is ice",
                       "units": "m", "valid_min": np.float32(0.0),
                       "cell_methods": "area: mean where sea_ice"}),
    "sivol": ("f4", {"standard_name": "sea_ice_thickness",
                     "long_name": "mean ice thickness A*h (ice volume per unit area)", "units": "m",
                     "valid_min": np.float32(0.0),
                     "cell_methods": "area: mean"}),
    "siu": ("f4", {"standard_name": "eastward_sea_ice_velocity", "long_name": "eastward ice velocity", "units": "m s-1"}),
    "siv": ("f4", {"standard_name": "northward_sea_ice_velocity", "long_name": "northward ice velocity", "units": "m s-1"}),
    "lon": ("f8", {"standard_name": "longitude", "long_name": "particle longitude", "units": "degrees_east"}),
    "lat": ("f8", {"standard_name": "latitude", "long_name": "particle latitude", "units": "degrees_north"}),
    "u": ("f4", {"standard_name": "eastward_sea_ice_velocity", "long_name": "particle eastward velocity", "units": "m s-1"}),
    "v": ("f4", {"standard_name": "northward_sea_ice_velocity", "long_name": "particle northward velocity", "units": "m s-1"}),
    "mass": ("f8", {"long_name": "ice mass carried by the particle", "units": "kg"}),
    "thickness": ("f4", {"standard_name": "sea_ice_thickness", "long_name": "particle floe thickness", "units": "m"}),
    "concentration": ("f4", {"standard_name": "sea_ice_area_fraction", "long_name": "particle concentration (SPH)",
                             "units": "1"}),
    "smoothing_length": ("f8", {"long_name": "SPH smoothing length of the particle", "units": "m"}),
    "alive": ("i1", {"long_name": "particle is active (1) or retired (0)", "units": "1",
                     "flag_values": np.array([0, 1], np.int8), "flag_meanings": "retired active"}),
}


def fill_value(dtype: str):
    """The _FillValue written for a variable of this dtype."""
    return {"f4": FILL_FLOAT32, "f8": FILL_FLOAT64, "i1": np.int8(-127)}[dtype]
