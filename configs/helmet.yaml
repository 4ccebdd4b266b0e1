# A helmet or handlebar camera on a bike or e-scooter (like the report's sets): head roll and
# drifting pitch, so both are estimated per frame; camera odometry.
preset: helmet
calibration:
  method: fused
odometry:
  source: auto
