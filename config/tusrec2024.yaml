# Paper-scale run on the real TUS-REC2024 data (GPU cluster). Used on top of the default config:
#   snakemake --configfile config/tusrec2024.yaml --profile <your cluster profile>
# Only the keys that differ from config/config.yaml are listed; every key is documented in
# config/README.md. Each stage keeps its keys in its own section below.

device: auto                       # CUDA when the job lands on a GPU node, else CPU
seeds: [0, 1, 2]                   # the paper's three runs for every row (config.yaml: five for the buildup rows)

data:
  source: tusrec
  # Point this at the unpacked TUS-REC2024 training set (the folder holding frames_transfs/,
  # landmarks/ and calib_matrix.csv; the validation/test layout is detected too). Not shipped:
  # the data are CC BY-NC-SA 4.0, download them from the challenge site.
  root: /path/to/TUS-REC2024/train
  name: tusrec2024
  skip_bad_scans: false
  min_frames: 16
  rotation_tol: 0.01               # measured poses: raise if the tracker export is noisier

simulate:                          # only used with data.source: synthetic - a full-size synthetic
                                   # twin of TUS-REC2024 (50 subjects x 24 scans x 500 frames of
                                   # 480 x 640, ~180 GB): the real data's sizes
  seed: 2024
  n_subjects: 50
  scans_per_subject: 24
  n_frames: 500
  image_size: [480, 640]
  landmarks_per_scan: 20

split:                             # the baselines' five folds: 30 train / 10 val / 10 test subjects
  n_folds: 5
  seed: 4
  train_folds: [0, 1, 2]
  val_folds: [3]
  test_folds: [4]
  test_subjects: folds             # real data: the test split is a fold (config.yaml: simulated held-out subjects)

preprocess:
  # Half the 480 x 640 acquisition size in both directions: keeps the aspect ratio (the public
  # reference code squeezes frames into 224 x 224 without resizing, which distorts and crops them;
  # the paper does not state a size) and 0.46 x 0.44 mm pixels, finer than the speckle the model
  # tracks. About 46 GB of cache for the 1,200 training scans (uncompressed, ~76 KB per frame).
  image_size: [240, 320]

flow:
  method: dis
  dis_preset: medium
  dis_finest_scale: null           # the preset's own (half resolution): ~10 ms/pair at 240 x 320
                                   # on one core, against ~38 ms at full resolution

contrastive:                       # the paper gives only alpha; delta/Delta are the authors' code
  embedding_dim: 64
  width: 32
  delta: 2
  delta_neg: 4
  margin: 0.2
  steps: 20000
  batch_size: 128
  lr: 0.001
  weight_decay: 1.0e-5
  seed: 0
  eval_every: 500
  eval_triplets: 4096

grouping:
  eps: 0.5
  min_samples: 2
  phase_smooth: 9                  # 20 frames/s: a 0.45 s window against hand tremor
  phase_speed_frac: 0.3
  figure_scan: null

tracking:
  experiment: ultrasodm-tusrec2024

evaluation:                        # metrics.md defaults; 2 frames per chunk keeps a 1600-frame
  drift_points: reference          # 480 x 640 scan well under 1.5 GB
  rate_denominator: path
  chunk_frames: 2

apply:                             # 10 test subjects x 24 scans of ~500 frames at 480 x 640
  split: test
  select_metric: final_score
  uncertainty: true
  compression: lzf
  keep_exports: false              # ~1 GB per scan even compressed: score, then delete

training:                          # paper scale on one GPU: EfficientNet-B1, D = 256
  epochs: 100
  steps_per_epoch: 1000            # 100 k steps of 16 windows, ~10 passes over the 1,200 training scans' pairs
  batch_size: 16                   # unused while batch_frames is set
  batch_frames: 112                # dynamic batching: 16 windows of 7 frames, 37 of 3 (same GPU load per step)
  curriculum: {start: 3, end: 7}   # the paper's 3 -> 7 frames
  window_stride: 1
  lr: 1.0e-4                       # the authors' AdamW settings and plateau schedule
  weight_decay: 1.0e-5
  schedule: plateau
  plateau_factor: 0.5
  plateau_patience: 10
  grad_clip: 1.0
  mixed_precision: true            # bfloat16 autocast (CUDA)
  gradient_checkpointing: true
  in_memory: false                 # ~46 GB of training cache: read windows from the HDF5 files
  num_workers: 4                   # worker processes reading the windows, each with its own HDF5 handles
  val_windows: 256
  architecture:
    dim: 256
    heads: 8
    head_hidden: 256
    dropout: 0.2
    efficientnet: {width_mult: 1.0, depth_mult: 1.1, out_stride: 32, stochastic_depth: 0.2}   # EfficientNet-B1
    resnet: {base_width: 64, out_stride: 32}                                                 # torchvision resnet18
    cnn: {widths: [32, 64, 128, 128]}
    flow_encoder: {widths: [16, 32, 64, 128, 128]}
    mamba: {n_layers: 2, d_state: 16, expand: 2}
    sampling: {tokens: 32, k: 8, tau_grad: 1.0}      # 240 x 320 at stride 32: 8 x 10 = 80 tokens per pair
  predict: {stride: 1, batch_size: 64}

variants:                          # the same rows as config/config.yaml (merged); add paper-scale ablations here
  # the paper's three runs for Table 1's comparison methods too (config.yaml trains them once, for its budget)
  cnn_of: {seeds: [0, 1, 2]}
  dc2net: {lr: null, seeds: [0, 1, 2]}   # lr: its synthetic-data rate (config.yaml) does not carry over: the shared training.lr
  ultrasom: {seeds: [0, 1, 2]}

report:                            # the paper's figure: baseline / optical flow / UltrasODM on 3 test scans
  ablation_metrics: [DE, FD, HD]
  trajectory:
    variants: [baseline, flow, ultrasodm]
    n_scans: 3
    equal_axes: false
  safety_loop:
    n_examples: 3

uncertainty:                       # the HITL layer on the paper-scale UltrasODM
  k: 10                            # the paper's K is not stated; 10 passes of the regressor head
  seed: 0
  passes_per_call: null            # all K batched: only the regressor head runs K times
  estimators:                      # label-free only: real scans carry no event labels
    candidates: [mc_dropout, ensemble, error_model]   # the learned error model fitted on the validation
    select: auroc_worst            # predictions; the best on validation gates and scales the intervals
  intervals: {alpha: 0.1, large_quantile: 0.75}   # 90 % conformal FD / DE bounds from the validation scans
  calibration:
    rule: sensitivity              # flag target_sensitivity of the validation frames above the acceptable error
    target_sensitivity: 0.8
    sigma2_quantiles: [0.8, 0.95]
    # A clinic sets its tolerance here in mm of per-frame (local) corner error, e.g. 0.2 / 0.5;
    # null keeps the data-driven levels (validation error quantiles), as in the default config.
    acceptable_error_mm: null
    critical_error_mm: null
    acceptable_error_quantile: 0.8
    critical_error_quantile: 0.95
    n_bins: 20                     # ~120,000 test frames: ~6,000 per bin
  weighting: {passes: 4, s0: null}

hitl:
  prompts:                         # rules are in mm and relative to recent frames: resolution free
    generator: rules               # real scans carry no event codes to learn the causes from
    gate: gate                     # ... nor an acquisition cascade: the error gate's flagged frames are prompted
    history: 30                    # 1.5 s at 20 frames/s
    contact_asymmetry: 0.2
    contact_brightness_ratio: 0.95
    blur_sharpness_ratio: 0.5
    slip_dx_mm: 1.2
    fast_speed_ratio: 2.0
    fast_elevational_decorrelation: 0.3   # the synthetic speckle's value: choose it again on real validation data (beam width)
  saliency: {n_examples: 4, ig_steps: 32}
  reacquisition: {random_control: true}   # the reacquisition rules run only on synthetic data
