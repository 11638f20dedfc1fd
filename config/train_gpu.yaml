# The GPU recipe (scripts/train_gpu.sh runs it): INTEGER without pose labels on a mix of
# simulated sensors and motions, with rotation augmentation, on one CUDA GPU in about
# 10 minutes.  Same schema as config/train_kitti.yaml (integer_ros/train/config.py);
# the script sets frames.sources (the sequences it simulates), frames.cache_dir, the
# device and the wall-clock caps of the two stages (sti.max_seconds,
# teacher_student.max_seconds): the step counts below are upper bounds, the caps end a
# stage early (checkpointed) on a slower GPU.
#   bash scripts/train_gpu.sh OUT          # OUT/student.pt, OUT/snapshots/, OUT/log.csv
seed: 0
deterministic: false        # CUDA: the deterministic scatter kernels cost speed; resumes drift in the last bits
data:
  voxel_size: 0.3           # FCGF / EYOC KITTI voxel
  min_range: 2.0
  max_range: 100.0          # full scans: test pairs reach 50 m, overlap lives far out
  max_points: 400000        # no cap: the 0.15 m store already keeps ~40k points per scan
model:
  checkpoint: none          # stage 1 starts from random weights (a path: from those)
  in_channels: 1
  out_channels: 32          # FCGF's descriptor width: the Registrator matches 32-D
  # Thinner than FCGF's (32, 64, 128, 256)/(64, 64, 64, 128): 8.8M parameters are 35 MB
  # (> the 20 MB budget) and 1.14 s per forward+backward of a KITTI pair here; these
  # widths are 2.1M parameters (8.5 MB) and 0.79 s.  The first level, which carries the
  # fine geometry, keeps its width; the coarse levels are narrowed most.
  channels: [32, 48, 64, 96]
  tr_channels: [48, 48, 48, 64]
  conv1_kernel_size: 5
  bn_momentum: 0.05
  device: cuda
  num_threads: 8            # CPU side of a step (voxelisation, kernel maps, FGC glue)
matching:
  mode: one_way             # METHOD.md: one-way NN (FGC's feature matching)
frames:
  sources: []              # set by scripts/train_gpu.sh
  cache_dir: data/cache/frames
  store_voxel_size: 0.15
pairs:
  pair_stride: 11           # EYOC
  gap_min: 1                # EYOC: 1 -> 30 frames over stage 2
  gap_max: 30
  batch_size: 4             # pairs per step on the GPU (FGCM and PBSA run per pair)
  # "fixed" (every pair at the scheduled gap) collapses once the gap passes ~15 (tIR
  # 0.83 -> 0.02).  "uniform" keeps training the short gaps the teacher labels well
  # while the range grows to 30.
  gap_sampling: uniform
  ramp_steps: 1000          # the gap reaches 30 early, so a capped stage 2 has seen it
sti:
  enabled: true
  steps: 8000               # upper bound; sti.max_seconds ends it on time
  batch_size: 4
  optim: {name: adam, lr: 0.001, final_lr_ratio: 0.1, weight_decay: 0.0001, grad_clip: 10.0}
teacher_student:
  steps: 4000               # upper bound; teacher_student.max_seconds ends it on time
  optim: {name: adam, lr: 0.0005, final_lr_ratio: 0.1, weight_decay: 0.0001, grad_clip: 10.0}
  ema_momentum: 0.99        # teacher time constant 100 steps, ~6 % of the stage
  student_init: teacher
loss:
  num_pos: 1024             # METHOD.md (FCGF)
  num_hn: 256
  pos_margin: 0.1
  neg_margin: 1.4
  pos_radius_voxels: 1.5
fgc:
  enabled: true
  num_samples: 2000         # per cloud; SC2-PCR is O(N^2) per FGC iteration on CPU
  seed_threshold: 0.8
  min_seeds: 64
  seed_max_ratio: 0.5
  top_ratio: 0.4            # paper
  max_iters: 100            # paper
  num_labels: 1024          # paper n_c
  min_inliers: 30           # fewer: the pose is not trusted, the pair gives no labels
  label_radius: 2.0         # EYOC
pbsa:
  enabled: true
  steps: 1                  # paper: "an InfoNCE step"
  lr: 0.001
  temperature: 0.07
abcont:
  enabled: true
  lambda_corr: 0.5
  num_pos: 256
  num_neg: 1024
  temperature: 0.07
mds:
  enabled: true
  voxel_size: 0.6
  lambda_sparse: 0.5
rotation:                   # train/turn.py: each scan of a pair turned on its own
  yaw_deg: 180.0            # the full circle: one description serves any heading
  tilt_deg: 5.0             # hand-held and small-robot sensors roll and pitch
  fraction: 1.0             # share of pairs turned (TRAINING.md: what turning costs far pairs)
  sti: true
  teacher_student: true
motion_gate:                # not in the paper; see integer_ros/train/motion_gate.py
  enabled: true             # far pairs' near-identity failures were what collapsed stage 2
  probe_gap: 2
  min_gap: 4
  tol_abs: 2.0
  tol_rel: 0.4
log:
  progress: false           # the script logs to OUT/train.log
  snapshot_every: 250       # students kept for picking on the validation split
  checkpoint_every: 100
  plot_every: 200
  tir_threshold: 0.6
