# TUS-REC-size smoke run on CPU. It takes the paper-scale settings of config/tusrec2024.yaml
# (240 x 320 model resolution, EfficientNet-B1 with D = 256, in_memory: false, chunked metrics)
# and runs them on three simulated subjects at the real frame size: 480 x 640, 500 frames per
# scan. Every stage runs with a tiny step count. What the run measures is what each job needs at
# that size: peak memory, time per pair and per scan, and bytes on disk. The table in
# docs/cluster.md extrapolates the full run from these figures. Read it after tusrec2024.yaml, in
# a clone of its own (it writes results/ like the default run):
#
#   snakemake --cores 2 --configfile config/tusrec2024.yaml config/ablations/tusrec_scale_smoke.yaml
#
# Kept small on purpose, and why:
# - four rows (Linear, baseline, + optical flow, UltrasODM): the cheapest and the costliest network
#   and the HITL stages. `null` drops a row.
# - a training batch of 14 frames instead of 112: on CPU the activations sit in host memory. The
#   GPU's share grows about linearly with batch_frames.
# - prediction stride 6 instead of 1: each pair is encoded once instead of six times.
# - prediction batches of 32 windows instead of 64: on CPU their activations sit in host memory
#   (64 took UltrasODM's prediction jobs to 8.2-8.3 GB); on a GPU node they sit in GPU memory.
# - the reacquisition re-estimates one test scan, without the random control: each condition
#   predicts the whole scan again from raw frames (~4 min each on 2 cores), and one scan gives
#   the per-scan cost.
data:
  source: synthetic
  root: results/data/synthetic
  name: synthetic-tusrec-scale

simulate:
  n_subjects: 3                    # one each for train, val and test (split below)
  test_subjects: 0
  scans_per_subject: 2
  n_frames: 500
  image_size: [480, 640]

split:                             # the fold layout of tusrec2024.yaml, one subject a fold
  n_folds: 3
  train_folds: [0]
  val_folds: [1]
  test_folds: [2]
  test_subjects: folds

seeds: [0]

contrastive:
  steps: 2
  batch_size: 32
  eval_every: 1
  eval_triplets: 64

training:
  epochs: 1
  steps_per_epoch: 2
  batch_frames: 14
  val_windows: 4
  predict: {stride: 6, batch_size: 32}

variants:
  cnn_of: null
  dc2net: null
  ultrasom: null
  flow_mamba: null
  flow_mamba_long: null
  dual_stream: null
  ultrasodm_uw: null
  ultrasodm_fps_only: null
  ultrasodm_nps_only: null
  linear: {seeds: [0]}

ablation:
  contrasts: [[ultrasodm, baseline]]
  drift_variants: []
  paper: null
  bootstrap: 200

uncertainty:
  seeds: [0]

hitl:
  saliency: {n_examples: 1, ig_steps: 4}
  reacquisition: {random_control: false, max_scans: 1}

tracking:
  experiment: ultrasodm-tusrec-scale-smoke

performance:
  scaling_lengths: [64, 256, 1024]
  scaling_repeats: 1
  streaming_max_frames: 50
