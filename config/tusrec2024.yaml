# Paper-scale run on the real TUS-REC2024 data (GPU cluster). Used on top of the default config:
#   snakemake --configfile config/tusrec2024.yaml --profile <your cluster profile>
# Only the keys that differ from config/config.yaml are listed; every key is documented in
# config/README.md. Each stage keeps its keys in its own section below.

device: auto                       # CUDA when the job lands on a GPU node, else CPU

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

split:                             # the baselines' five folds: 30 train / 10 val / 10 test subjects
  n_folds: 5
  seed: 4
  train_folds: [0, 1, 2]
  val_folds: [3]
  test_folds: [4]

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
