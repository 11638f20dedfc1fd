# The allround student onto the register node's widths and 0.5 m voxels
# (integer-ros distill; schema: integer_ros/train/config.py, section distill; recipe and
# results: docs/TRAINING.md). No poses: each student voxel (0.5 m) learns the allround
# network's descriptor of the 0.3 m voxel its first point lies in, on the sensor mix of
# scripts/train_gpu.sh. It starts from coarse50 (config/distill_coarse50.yaml).
#
#   SIM_ONLY=1 DATA=data/mix bash scripts/train_gpu.sh data/mix    # the sensor mix, ~5 min
#   integer-ros distill --config config/distill_allround50.yaml --out RUN    # --resume after a kill
#   cp RUN/student.pt integer_ros/weights/student_allround50.pt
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
  channels: [16, 24, 32, 48]          # coarse50's widths
  tr_channels: [24, 24, 24, 32]
  conv1_kernel_size: 5
  bn_momentum: 0.05
  device: cpu
  num_threads: 2
frames:
  sources:                  # scripts/train_gpu.sh's sequences (kitti00/05 need the KITTI poses)
    - data/mix/hdl64_a
    - data/mix/hdl64_b
    - data/mix/os128
    - data/mix/hdl32
    - data/mix/wide_a
    - data/mix/wide_b
    - data/mix/robot
    - data/mix/kitti00
    - data/mix/kitti05
    - ../shared/data/kitti_real_11
  cache_dir: data/mix/cache
  store_voxel_size: 0.15
distill:
  teacher: allround
  steps: 2000
  optim: {name: adam, lr: 0.001, final_lr_ratio: 0.01, weight_decay: 0.0001}
  max_gap: 10
  yaw_deg: 180              # both scans of a step turned by one yaw, teacher and student alike
  student_voxel_size: 0.5
  init: coarse50
log:
  checkpoint_every: 100
  snapshot_every: 500
