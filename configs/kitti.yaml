# KITTI raw drives converted with `skyfix import-kitti`: a car-mounted camera at 1.66 m with a
# known mount, and Velodyne scans for LiDAR odometry.
preset: kitti
calibration:
  method: auto          # fixed where sequence.yaml gives pitch/roll, else estimated
odometry:
  source: kiss-icp
  voxel_size_m: 1.0
  max_range_m: 100.0
