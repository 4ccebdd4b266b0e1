"""skyfix visual front end: calibration, IPM/BEV, aerial windows, matchers, registration, odometry.

Imports ``fusion.core`` only (never ``backend``)."""
