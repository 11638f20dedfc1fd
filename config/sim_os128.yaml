# A 128-beam spinning LiDAR (uniform +22.5..-22.5 deg, 1024 steps, 120 m: Ouster OS1-128
# layout) on a procedural drive with large turns: 30-150 deg every ~50 m of road.
#   integer-ros simulate out/sim_os128 --config config/sim_os128.yaml
seed: 11
trajectory:
  source: procedural
  frames: 200
  speed: 7.0             # m/s at 10 Hz: 0.7 m between scans
  turn_every: 50.0       # mean road between turns (m)
  max_turn_deg: 150.0    # turns of 20-150 deg on radii of 15-45 m
sensor:
  preset: os128
  mount_height: 1.8
scene:
  moving_cars: 3
  pedestrians: 6
  clutter_density: 0.1
