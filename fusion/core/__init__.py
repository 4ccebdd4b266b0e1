"""skyfix core: measurement types, frames, units, geodesy, raster georeferences, config schema.

This package imports numpy, pyproj and pydantic only; every other skyfix package may use it.
"""

from fusion.core.errors import InputError, SkyfixError
from fusion.core.types import AbsoluteFix, Estimate, FixQuality, GpsFix, OdometryDelta

__all__ = [
    "AbsoluteFix",
    "Estimate",
    "FixQuality",
    "GpsFix",
    "InputError",
    "OdometryDelta",
    "SkyfixError",
]
