# A small ground robot: the wide-FOV sensor 0.5 m above the ground, 0.8 m/s, turns of
# 30-150 deg on the spot at 45 deg/s, little sway, in the small cluttered scene of
# config/sim_wide_handheld.yaml.
#   integer-ros simulate out/sim_robot --config config/sim_robot.yaml
seed: 31
trajectory:
  source: wander
  frames: 200
  speed: 0.8
  walk_time: 5.0
  max_turn_deg: 150.0
  turn_rate_deg: 45.0
  turn_speed_ratio: 0.0  # turns on the spot
  roll_deg: 1.0
  hill_amplitude: 0.2
sensor:
  preset: wide90
  mount_height: 0.5
  min_range: 0.3
  ego_box: [-0.35, 0.35, -0.3, 0.3, -0.5, -0.1]  # the robot's body below the sensor
scene:
  corridor: 30.0
  path_margin: 40.0
  road_width_min: 3.0
  road_width_max: 5.0
  sidewalk_width: 2.0
  lot_length_min: 4.0
  lot_length_max: 14.0
  setback_max: 2.0
  building_height_min: 3.0
  building_height_max: 10.0
  building_prob: 0.5
  open_prob: 0.05
  park_prob: 0.3
  tree_spacing: 4.0
  pole_spacing: 7.0
  parked_car_prob: 0.0    # a 3-5 m lane has no room for parked cars
  bush_density: 0.15
  side_street_spacing: 40.0
  second_row: false
  moving_cars: 0
  pedestrians: 8
  clutter_density: 0.6
