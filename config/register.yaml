# Parameters of the register node (ros2 run integer_ros register --ros-args --params-file THIS).
# The same keys configure the CLI (integer-ros align/evaluate --config THIS) and are
# documented in integer_ros/config.py, which is the one schema: unknown keys are an error.
# Nested keys are the ROS parameter names: data.voxel_size, sc2pcr.inlier_threshold, ...
/**:   # every node it is given to, namespaced or not (ros2 launch ... namespace:=front)
  ros__parameters:
    data:
      voxel_size: 0.5           # the coarse50 network's grid: set the one your checkpoint was trained at
      min_range: 2.0
      max_range: 40.0           # the node's crop; the CLI's pairs up to 50 m apart take 100 (integer_ros/config.py)
      max_points: 400000
      deskew: false             # constant-velocity motion compensation (per-point times)
      level: true               # describe each scan levelled (its ground onto +z)
    model:
      checkpoint: coarse50      # the node's network (integer_ros/config.py); widths come from the checkpoint
      device: cpu
      num_threads: 1            # per stage: node.pipeline runs two (integer_ros/config.py)
      parallel_pair: true       # pair mode: the two scans described at once, one core each
    matching:
      num_samples: 1200         # the CLI's pairs 5-50 m apart take 5000 (integer_ros/config.py)
      mode: one_way
      topk: 2
    sc2pcr:
      d_thr: 0.6
      nms_radius: 0.6
      seed_ratio: 0.2
      k1: 30
      k2: 20
      power_iters: 20
      power_tol: 0.0001
      inlier_threshold: 0.6
      refine_threshold: 1.2
      refine_iters: 20
      max_correspondences: 8000
    fpfh:
      voxel_size: 0.3
      normal_radius: 1.0
      normal_max_nn: 30
      feature_radius: 2.5
      feature_max_nn: 100
    ransac:
      distance_threshold: 0.6
      max_iterations: 100000
      confidence: 0.999
      ransac_n: 3
      mutual_filter: false
    registration:
      method: auto             # auto (learned, FPFH too when it is weak) | learned | fpfh | fpfh-ransac
      min_inliers: 50
      min_inlier_ratio: 0.0
      min_constraint_ratio: 0.01
      icp_refine: false
      icp_threshold: 0.6
      seed: 0
      yaw_priors_deg: []
      yaw_retry_below_overlap: 0.5
      yaw_switch_margin: 0.05
      overlap_height: 0.7
      pose_alternatives: 0
      auto_min_inliers: 5      # method auto: FPFH also runs below this many inliers,
      auto_min_overlap: 0.5    # or below this above-ground overlap (or a degenerate scene)
      auto_switch_margin: 0.02 # FPFH's pose needs this much more overlap to replace it
      auto_score_voxel: 0.15   # the choice scores the scans' points at this voxel, within it (m)
      auto_confirm_keypoints: true  # and FPFH's pose must overlap more keypoints too
    node:
      mode: sequential
      keyframe_distance: 0.0
      keyframe_time: 0.0
      pair_slop: 0.05
      qos: auto                 # reliable while every input publisher is; else best effort
      reliable_depth: 100
      queue_size: 1             # waiting scans; when full the oldest is dropped
      pipeline: true     # describe the next scan while this one registers (2 cores); false: one core
      executor_threads: 1   # the callbacks' executor: 1 single-threaded, more multi-threaded
      odom_frame: odom
      sensor_frame: ''
      base_frame: ''            # e.g. base_link; '': the odometry is of the sensor frame
      base_T_sensor: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]   # x y z roll pitch yaw of the sensor in base_frame
      extrinsic_from_tf: false   # true: base_T_sensor from /tf_static (needs tf2_msgs)
      publish_tf: auto          # odom -> base on /tf: auto | true | false
      invert_tf: false          # publish base -> odom (wheel odometry owns the tree)
      cloud_voxel_size: 0.5
      local_map_scans: 20
      path_max_length: 10000
      diagnostics_period: 1.0
      weights_topic: integer_ros/weights   # relative: resolved in the node's namespace
      watch_weights: true
