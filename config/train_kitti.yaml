# Stage 1 and the first stage-2 run of the shipped weights (integer_ros/weights/
# student_kitti.pt): INTEGER without pose labels, sized for ~2 h on a 2-core CPU.
# Schema: integer_ros/train/config.py (unknown keys are an error); values METHOD.md gives
# are kept, the others are chosen here and justified in the schema's comments or below.
# The whole recipe and its results: docs/TRAINING.md.
#
# Data (poses inside are read for the tIR curve only):
#   integer-ros simulate data/sim_kitti --split          # sequences 00-10, 200 scans each
#   integer-ros train --config config/train_kitti.yaml   # add --resume after a kill
# Results: results/train-train_kitti/{student.pt,teacher_sti.pt,log.csv,curves.png,
# snapshots/student_tsNNNNN.pt}; pick among the snapshots on the validation split:
#   integer-ros evaluate data/bags/sim06 data/bags/sim07 --pair-stride 5 \
#     --compare learned@A.pt,learned@B.pt ...
#
# Wall time on a 2-core CPU (AMD EPYC, torch 2.13.0, 2 threads; ~20k voxels of 0.3 m per
# scan), step times from log.csv:
#   stage 1 (STI)  0.49 s/step median x 3000 = 26 min
#   stage 2 (T-S)  3.36 s/step median, p95 5.2 (FGCM 0.1-0.3 s of it, the motion gate's
#                  probe ~0.3 s) x 1200 = 69 min of step time, 71 min wall, RSS ~1.4 GB flat
#   caching 1211 scans once ~2 min, plots, checkpoints and snapshots ~2 min
# -> about 1 h 40 - 2 h 20.  Kill it any time and rerun with --resume.
# The shipped weights run stage 2 a second time, from this run's student (validation mRR
# 62.6 -> 67.9 on sim 06 + 07, 354 pairs), 2.4 s/step x 900 = 37 min:
#   integer-ros train --config config/train_kitti.yaml --set model.checkpoint=RUN/student.pt \
#     --set sti.enabled=false --set seed=2 --set teacher_student.steps=900 \
#     --set pairs.ramp_steps=100 --set teacher_student.optim.lr=0.0003 \
#     --set log.snapshot_every=150 --out RUN2
# so the whole recipe takes about 2 h 20 - 3 h on the 2-core CPU.
# On a CUDA GPU (--device cuda) raise the schedule from the same command, e.g.
#   --set sti.steps=20000 --set teacher_student.steps=20000 --set pairs.batch_size=4
seed: 0
deterministic: true         # bit-identical resumes (torch deterministic algorithms)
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
  # (> the 20 MB budget) and 1.14 s per forward+backward of a KITTI pair on the 2-core
  # CPU; these widths are 2.1M parameters (8.5 MB) and 0.79 s.  The first level, which carries the
  # fine geometry, keeps its width; the coarse levels are narrowed most.
  channels: [32, 48, 64, 96]
  tr_channels: [48, 48, 48, 64]
  conv1_kernel_size: 5
  bn_momentum: 0.05
  device: cpu               # "auto": CUDA when present
  num_threads: 2            # one per core of a 2-core CPU
matching:
  mode: one_way             # METHOD.md: one-way NN (FGC's feature matching)
frames:
  sources:
    - data/sim_kitti/sequences/00
    - data/sim_kitti/sequences/01
    - data/sim_kitti/sequences/02
    - data/sim_kitti/sequences/03
    - data/sim_kitti/sequences/04
    - data/sim_kitti/sequences/05
    - ../shared/data/kitti_real_11   # 11 real HDL-64E scans, no poses: STI and a few pairs
  cache_dir: data/cache/frames
  store_voxel_size: 0.15
pairs:
  pair_stride: 11           # EYOC
  gap_min: 1                # EYOC: 1 -> 30 frames over stage 2
  gap_max: 30
  batch_size: 1             # CPU; FGCM and PBSA run per batch
  # "fixed" puts every pair at the scheduled gap; "uniform" keeps training the short gaps
  # the teacher labels well while the range grows to 30 (docs/TRAINING.md).
  gap_sampling: uniform
sti:
  enabled: true
  steps: 3000               # ~26 min, a fifth of the budget (the STI loss still falls at 150)
  batch_size: 1
  optim: {name: adam, lr: 0.001, final_lr_ratio: 0.1, weight_decay: 0.0001, grad_clip: 10.0}
teacher_student:
  steps: 1200               # 71 min on 2 cores; the 30-frame gap is reached at the last step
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
motion_gate:                # not in the paper; see integer_ros/train/motion_gate.py
  enabled: true             # without it far pairs' near-identity failures collapse stage 2
  probe_gap: 2
  min_gap: 4
  tol_abs: 2.0
  tol_rel: 0.4
log:
  progress: true
  snapshot_every: 100       # students kept for picking on the validation split
  checkpoint_every: 50      # a kill loses at most ~3 min of stage 2
  plot_every: 50
  tir_threshold: 0.6
