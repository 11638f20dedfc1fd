# The coarse student once more, onto 0.5 m voxels: the register node's network
# (integer-ros distill; schema: integer_ros/train/config.py, section distill; recipe and
# results: docs/TRAINING.md). No poses: each student voxel (0.5 m) learns the shipped
# network's descriptor of the 0.3 m voxel its first point lies in. It starts from the
# coarse student (0.4 m, config/distill_coarse.yaml).
#
#   integer-ros simulate data/sim_kitti --split
#   integer-ros distill --config config/distill_coarse50.yaml --out RUN    # --resume after a kill
#   cp RUN/student.pt integer_ros/weights/student_kitti_coarse50.pt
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
  steps: 1000
  optim: {name: adam, lr: 0.001, final_lr_ratio: 0.01, weight_decay: 0.0001}
  max_gap: 10
  yaw_deg: 180
  student_voxel_size: 0.5
  init: coarse
log:
  checkpoint_every: 100
  snapshot_every: 500
