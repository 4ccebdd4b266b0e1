# A helmet or handlebar camera on a bike or e-scooter (like the report's sets): head roll and
# drifting pitch, so both are estimated per frame; camera odometry.
preset: helmet
calibration:
  method: fused
odometry:
  source: auto
  vo_cv_arc: false  # the head turns: the direction of travel is not the camera's heading
