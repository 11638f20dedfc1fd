# Parameters of the adapt node (ros2 run integer_ros adapt --ros-args --params-file THIS).
# The schema is AdaptNodeConfig in integer_ros/train/adapt/config.py; its training sections are
# the offline trainer's (integer_ros/train/config.py), with the same meaning and defaults.
# Unknown keys are an error. Nested keys are the ROS parameter names: adapt.out_dir, ...
# model.checkpoint: the weights to start from ('default': the bundled ones; a path;
# 'none': a seeded random start); a restart resumes from adapt.out_dir instead.
# Online: constant lr (optim.final_lr_ratio unused), teacher_student.student_init unused;
# pair gaps come from schedule.* in seconds of scan stamps (pairs.gap_min, gap_max,
# pair_stride, ramp_steps and teacher_student.steps unused). What is published is decided
# by probe.* (a pose-free score on fixed buffered pairs); see integer_ros/train/adapt/.
# For a new sensor, `integer-ros adapt-experiment` prints the data.* and schedule.*
# values derived from a bag of it.
adapt:
  ros__parameters:
    seed: 0
    deterministic: true
    data:
      voxel_size: 0.3
      min_range: 2.0
      max_range: 100.0
      max_points: 400000
    model:
      checkpoint: default
      in_channels: 1
      out_channels: 32
      channels: [32, 64, 128, 256]
      tr_channels: [64, 64, 64, 128]
      conv1_kernel_size: 5
      bn_momentum: 0.05
      device: cpu
      num_threads: 0
    matching:
      num_samples: 5000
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
    pairs:
      pair_stride: 11
      gap_min: 1
      gap_max: 30
      batch_size: 1
      gap_sampling: uniform     # as config/train_kitti.yaml
    teacher_student:
      steps: 4000
      optim:
        name: adam
        # from trained weights: at 0.001 every interval on the real wide-FOV scans of
        # docs/ADAPTATION.md lost half the probe score in 20 steps and was rolled back
        lr: 0.0003
        final_lr_ratio: 0.1
        momentum: 0.8
        weight_decay: 0.0001
        grad_clip: 10.0
      ema_momentum: 0.99
      student_init: teacher
    loss:
      num_pos: 1024
      num_hn: 256
      pos_margin: 0.1
      neg_margin: 1.4
      pos_radius_voxels: 1.5
    fgc:
      enabled: true
      num_samples: 2000
      seed_threshold: 0.8
      min_seeds: 64
      seed_max_ratio: 0.5
      top_ratio: 0.4
      max_iters: 100
      cos_guard: 0.05
      num_labels: 1024
      min_inliers: 30
      label_radius: 2.0
    pbsa:
      enabled: true
      steps: 1
      lr: 0.001
      temperature: 0.07
      num_pos: 256
      max_hard: 512
    abcont:
      enabled: true
      lambda_corr: 0.5
      num_pos: 256
      num_neg: 1024
      temperature: 0.07
      inlier_threshold: 0.6
    mds:
      enabled: true
      voxel_size: 0.6
      lambda_sparse: 0.5
    motion_gate:                # integer_ros/train/motion_gate.py; as config/train_kitti.yaml
      enabled: true
      probe_gap: 2
      min_gap: 4
      tol_abs: 2.0
      tol_rel: 0.4
    adapt:
      out_dir: results/adapt
      resume: true
      checkpoint_every: 50
      keep_last: 3
      max_steps: 0
      buffer_max_scans: 300
      buffer_max_mb: 512.0
      store_voxel_size: 0.15
      max_scan_interval: 1.0
      min_scans: 10
    schedule:                   # pair gaps in seconds; the top gap grows while labels are healthy
      gap_min_s: 0.1
      gap_max_s: 3.0
      start_s: 0.5
      grow_s: 0.5
      shrink: 0.5
      healthy_labelled: 0.8
      healthy_inliers: 100.0
    guard:
      min_teacher_inliers: 30.0
      min_labelled: 0.5
      min_inliers_vs_first: 0.5
    probe:                      # published only when this score beats the best by margin
      pairs: 8
      agree_trans_m: 0.6
      agree_rot_deg: 3.0
      inlier_weight: 1.0
      margin: 0.01
      rollback_below: 0.0
      reference_icp: true
      min_reference_inliers: 50
      min_span_s: 0.0
      num_samples: 2500
      fpfh:
        voxel_size: 0.3
        normal_radius: 1.0
        normal_max_nn: 30
        feature_radius: 2.5
        feature_max_nn: 100
    node:
      qos: sensor_data
      reliable_depth: 100
      weights_topic: integer_ros/weights   # relative: resolved in the node's namespace
      diagnostics_period: 1.0
