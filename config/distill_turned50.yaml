# coarse50 taught to describe a scan the same at every heading: the register node's
# network for sensors that turn (hand-held, small robots), at its speed (integer-ros
# distill; schema: integer_ros/train/config.py, section distill; docs/TRAINING.md).
# The teacher (the shipped weights, 0.3 m) sees each scan as recorded; the student sees
# it turned by its own random yaw, on 0.5 m voxels, and learns the teacher's descriptor
# of the voxel each of its voxels' first point lies in. No poses. It starts from coarse50.
#
#   integer-ros simulate data/sim_kitti --split
#   integer-ros distill --config config/distill_turned50.yaml --out RUN    # --resume after a kill
#   cp RUN/student.pt integer_ros/weights/student_kitti_turned50.pt
#
seed: 0
data:
  voxel_size: 0.3
  min_range: 2.0
  max_range: 100.0
  max_points: 400000
model:
  checkpoint: none
  in_channels: 1
  out_channels: 32          # the teacher's descriptor width
  # 0.53M parameters against the teacher's 2.13M and the narrow student's 1.04M
  # (docs/RESULTS.md, "The register node at 10 Hz")
  channels: [16, 24, 32, 48]
  tr_channels: [24, 24, 24, 32]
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
  steps: 1500
  optim: {name: adam, lr: 0.001, final_lr_ratio: 0.01, weight_decay: 0.0001}
  max_gap: 10
  yaw_deg: 0                 # the teacher's scans as recorded
  student_turn_deg: 180      # the student's: any heading
  student_voxel_size: 0.5
  init: coarse50
log:
  checkpoint_every: 100
  snapshot_every: 500
