"""WGS84 <-> the working CRS (metres, x easting, y northing).

Latitude/longitude become metres exactly once, in the loaders, through :class:`WorkingFrame`.
All transformers use ``always_xy=True``: arguments are named ``lon_deg`` and ``lat_deg`` and are
passed in that order, so pyproj's (lat, lon) axis order of EPSG:4326 cannot bite.
"""

from __future__ import annotations

import numpy as np
from pyproj import CRS, Transformer
from pyproj.exceptions import CRSError


def utm_epsg_for(lon_deg: float, lat_deg: float) -> int:
    """EPSG code of the WGS84 UTM zone containing (lon, lat), with the Norway and Svalbard exceptions."""
    if not (-80.0 <= lat_deg <= 84.0):
        raise ValueError(f"latitude {lat_deg} is outside the UTM range [-80, 84]")
    zone = int((lon_deg + 180.0) // 6.0) + 1
    zone = min(max(zone, 1), 60)
    if 56.0 <= lat_deg < 64.0 and 3.0 <= lon_deg < 12.0:
        zone = 32
    if 72.0 <= lat_deg < 84.0:
        for z, (lo, hi) in {31: (0, 9), 33: (9, 21), 35: (21, 33), 37: (33, 42)}.items():
            if lo <= lon_deg < hi:
                zone = z
    return (32600 if lat_deg >= 0 else 32700) + zone


def parse_crs(text: str) -> CRS:
    """A pyproj CRS from 'EPSG:32632', a WKT or PROJ string; raises ValueError naming the text."""
    try:
        return CRS.from_user_input(text)
    except CRSError as e:
        raise ValueError(f"not a CRS: {text!r} ({e})") from None


class WorkingFrame:
    """The metric working CRS of a sequence and its conversions.

    ``to_xy(lon_deg, lat_deg)`` gives (x, y) metres; ``to_lonlat(x, y)`` the inverse; both take
    scalars or arrays. ``from_crs(other)`` converts (x, y) from another projected CRS.
    """

    def __init__(self, crs: CRS | str | int) -> None:
        self.crs = crs if isinstance(crs, CRS) else (CRS.from_epsg(crs) if isinstance(crs, int) else parse_crs(crs))
        if not self.crs.is_projected:
            raise ValueError(f"working CRS must be projected (metres), got {self.crs.to_string()}")
        unit = self.crs.axis_info[0].unit_name if self.crs.axis_info else "metre"
        if unit not in ("metre", "meter", "m"):
            raise ValueError(f"working CRS must have metre axes, got {unit!r} ({self.crs.to_string()})")
        self._fwd = Transformer.from_crs("EPSG:4326", self.crs, always_xy=True)
        self._inv = Transformer.from_crs(self.crs, "EPSG:4326", always_xy=True)
        self._others: dict[str, Transformer] = {}

    @classmethod
    def utm_for(cls, lon_deg: float, lat_deg: float) -> WorkingFrame:
        """The UTM zone of one position (the first GPS fix, by the sequence format)."""
        return cls(utm_epsg_for(lon_deg, lat_deg))

    @property
    def name(self) -> str:
        epsg = self.crs.to_epsg()
        return f"EPSG:{epsg}" if epsg else self.crs.to_string()

    def to_xy(self, lon_deg: float | np.ndarray, lat_deg: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x, y = self._fwd.transform(np.asarray(lon_deg, dtype=np.float64), np.asarray(lat_deg, dtype=np.float64),
                                   errcheck=True)
        return np.asarray(x), np.asarray(y)

    def to_lonlat(self, x: float | np.ndarray, y: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lon, lat = self._inv.transform(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64),
                                       errcheck=True)
        return np.asarray(lon), np.asarray(lat)

    def from_crs(self, other: CRS | str, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x, y) given in ``other`` -> (x, y) in the working CRS."""
        o = other if isinstance(other, CRS) else parse_crs(other)
        if o == self.crs:
            return np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
        key = o.to_wkt()
        if key not in self._others:
            self._others[key] = Transformer.from_crs(o, self.crs, always_xy=True)
        xx, yy = self._others[key].transform(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64),
                                             errcheck=True)
        return np.asarray(xx), np.asarray(yy)

    def same_as(self, other: CRS | str) -> bool:
        o = other if isinstance(other, CRS) else parse_crs(other)
        return bool(o == self.crs)


def compass_to_yaw(heading_deg: float | np.ndarray) -> float | np.ndarray:
    """Compass heading (degrees clockwise from north) -> yaw (radians counter-clockwise from east).

    The only place compass headings are converted; loaders call it, nothing else does.
    """
    return np.deg2rad(90.0 - np.asarray(heading_deg)) if isinstance(heading_deg, np.ndarray) else float(
        np.deg2rad(90.0 - heading_deg))
