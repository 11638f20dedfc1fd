# A wide vertical FOV, short-range LiDAR (uniform +45..-45 deg, 128 beams, 40 m: Ouster
# OS0-128 layout) carried by hand through a small, cluttered scene: a 3-5 m lane lined
# with short lots, low buildings close by, dense trees, poles, parked cars and small
# objects. Walks of ~3 s at 1.3 m/s, turns of 20-120 deg at 60 deg/s, heading sway,
# roll/pitch sway and a gait bob.
#   integer-ros simulate out/sim_wide --config config/sim_wide_handheld.yaml
seed: 21
trajectory:
  source: wander
  frames: 200
  speed: 1.3             # walking
  walk_time: 3.0
  max_turn_deg: 120.0
  turn_rate_deg: 60.0
  turn_speed_ratio: 0.4
  sway_yaw_deg: 4.0
  roll_deg: 3.0
  bob: 0.03
  hill_amplitude: 0.3
sensor:
  preset: wide90
  mount_height: 1.4      # held at chest height
  min_range: 0.5
  ego_box: []            # no vehicle around the sensor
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
