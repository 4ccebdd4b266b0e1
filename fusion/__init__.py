"""skyfix: GNSS track correction with a ground camera, an aerial orthophoto and a factor graph."""

__version__ = "0.1.0"
