# The narrow student taught to describe a scan the same at every heading (integer-ros
# distill; schema: integer_ros/train/config.py, section distill; docs/TRAINING.md).
# The teacher (the shipped weights) sees each scan as recorded; the student sees it turned
# by its own random yaw and learns the teacher's descriptor of the voxel each of its
# points lies in. No poses.
#
#   integer-ros simulate data/sim_kitti --split
#   integer-ros distill --config config/distill_turned.yaml --out RUN    # --resume after a kill
seed: 0
data:
  voxel_size: 0.3
  min_range: 2.0
  max_range: 100.0
  max_points: 400000
model:
  checkpoint: none
  in_channels: 1
  out_channels: 32
  channels: [24, 32, 48, 64]     # the narrow student's widths: it starts from those weights
  tr_channels: [32, 32, 32, 48]
  conv1_kernel_size: 5
  bn_momentum: 0.05
  device: cpu
  num_threads: 2
frames:
  sources:
    - data/sim_kitti/sequences/00
    - data/sim_kitti/sequences/01
    - data/sim_kitti/sequences/02
    - data/sim_kitti/sequences/03
    - data/sim_kitti/sequences/04
    - data/sim_kitti/sequences/05
    - ../shared/data/kitti_real_11
distill:
  teacher: default
  init: narrow
  steps: 3000
  optim: {name: adam, lr: 0.001, final_lr_ratio: 0.01, weight_decay: 0.0001}
  max_gap: 10
  yaw_deg: 0                 # the teacher's scans as recorded
  student_turn_deg: 180      # the student's: any heading
log:
  checkpoint_every: 100
  snapshot_every: 500
