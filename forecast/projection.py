"""The scene's local projection: metres about the scene centre (azimuthal equidistant)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pyproj import Transformer


@dataclass
class LocalProjection:
    """Azimuthal-equidistant projection centred on (lon0, lat0), WGS84.

    Distances from the centre are exact; at Bohai scales (a few hundred km) the
    scale error elsewhere is below 0.2%.
    """

    lon0: float
    lat0: float
    _fwd: Transformer = field(init=False, repr=False)
    _inv: Transformer = field(init=False, repr=False)

    def __post_init__(self):
        crs = f"+proj=aeqd +lat_0={self.lat0} +lon_0={self.lon0} +datum=WGS84 +units=m +no_defs"
        self._fwd = Transformer.from_crs("EPSG:4326", crs, always_xy=True)
        self._inv = Transformer.from_crs(crs, "EPSG:4326", always_xy=True)

    @property
    def proj4(self) -> str:
        return f"+proj=aeqd +lat_0={self.lat0} +lon_0={self.lon0} +datum=WGS84 +units=m +no_defs"

    @classmethod
    def for_bbox(cls, bbox) -> "LocalProjection":
        lon_min, lat_min, lon_max, lat_max = bbox
        return cls(0.5 * (lon_min + lon_max), 0.5 * (lat_min + lat_max))

    def forward(self, lon, lat):
        x, y = self._fwd.transform(np.asarray(lon, float), np.asarray(lat, float))
        return np.asarray(x), np.asarray(y)

    def inverse(self, x, y):
        lon, lat = self._inv.transform(np.asarray(x, float), np.asarray(y, float))
        return np.asarray(lon), np.asarray(lat)

    def box_extent(self, bbox, samples: int = 65) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) m of the lon/lat box [lon_min, lat_min, lon_max,
        lat_max], its four edges sampled at ``samples`` points each (the box's edges are
        curves in this projection)."""
        x, y = self.forward(*box_ring(bbox, samples))
        return float(x.min()), float(y.min()), float(x.max()), float(y.max())

    def vector_rotation(self, lon, lat):
        """Angle (radians) from geographic east to projected x at each point, so that
        (u_x, v_y) = R(angle) (u_east, v_north). Found by finite differences of the projection."""
        lon = np.asarray(lon, float)
        lat = np.asarray(lat, float)
        x0, y0 = self.forward(lon, lat)
        x1, y1 = self.forward(lon + 1e-4, lat)
        return np.arctan2(y1 - y0, x1 - x0)


def box_ring(bbox, samples: int) -> tuple[np.ndarray, np.ndarray]:
    """(lon, lat) of the lon/lat box [lon_min, lat_min, lon_max, lat_max] as a closed ring
    walked anticlockwise, each of its four edges sampled at ``samples`` points."""
    lon_min, lat_min, lon_max, lat_max = bbox
    t = np.linspace(0.0, 1.0, samples)
    lon = np.concatenate([lon_min + (lon_max - lon_min) * t, np.full(samples, lon_max),
                          lon_max - (lon_max - lon_min) * t, np.full(samples, lon_min)])
    lat = np.concatenate([np.full(samples, lat_min), lat_min + (lat_max - lat_min) * t,
                          np.full(samples, lat_max), lat_max - (lat_max - lat_min) * t])
    return lon, lat
