# A helmet or handlebar camera on a bike or e-scooter (like the report's sets): head roll and
# drifting pitch, so both are estimated per frame; camera odometry.
preset: helmet
calibration:
  method: fused
odometry:
  source: auto
  vo_cv_arc_deg: 20.0  # the head turns away from the direction of travel
