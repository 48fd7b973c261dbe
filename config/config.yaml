# Default configuration: the whole reproduction on the built-in synthetic TUS-REC dataset,
# sized for a 2-core laptop (target: <= 30 min with `snakemake --cores 2`).
# Every key is documented in config/README.md and checked by workflow/schemas/config.schema.yaml.

seed: 0            # master seed for anything not seeded below
device: cpu        # cpu | cuda | auto (cuda when available)

data:
  source: synthetic                # synthetic: simulate into root; tusrec: read real data from root
  root: results/data/synthetic     # dataset root (training layout)
  name: synthetic-tusrec
  skip_bad_scans: false            # true: skip invalid scans (listed in the validation report)

simulate:
  seed: 2024
  n_subjects: 10
  scans_per_subject: 4
  n_frames: 120
  image_size: [120, 160]           # H, W rendered (S rescaled from 480 x 640)

split:
  n_folds: 5
  seed: 4
  train_folds: [0, 1, 2]
  val_folds: [3]
  test_folds: [4]

preprocess:
  image_size: [64, 80]             # H, W at model resolution

flow:
  method: dis                      # dis | farneback
  dis_preset: medium               # ultrafast | fast | medium (ultrafast/fast fail at <= 160 px)

contrastive: {}

grouping: {}

tracking:
  uri: sqlite:///results/mlflow/mlflow.db
  artifact_root: results/mlflow/artifacts
  experiment: ultrasodm-synthetic

seeds: [0, 1, 2]

training: {}

variants: {}

evaluation: {}

uncertainty: {}

hitl: {}

report: {}
