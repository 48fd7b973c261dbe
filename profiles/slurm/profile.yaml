# Run the workflow on a SLURM cluster (Snakemake SLURM executor plugin, installed with the package):
#
#   snakemake --profile profiles/slurm --configfile config/tusrec2024.yaml
#
# Every rule becomes one sbatch job; the login node only schedules. See docs/cluster.md.
# Site settings are left to you: uncomment and fill `slurm_partition` / `slurm_account` below
# (a --default-resources on the command line would replace the whole default-resources block).
# Snakemake also loads profiles/default (the workflow's own profile) under this one; nothing there
# is site-specific.
executor: slurm
jobs: 50                  # at most this many jobs queued or running at once
latency-wait: 60          # seconds to wait for outputs to appear on a shared file system
retries: 1                # resubmit a job once (pre-empted nodes, transient I/O errors)
keep-going: true          # one failed variant/seed does not stop the others
# software-deployment-method: conda   # uncomment to build envs/ultrasodm.yaml on the nodes

# Resources of every job unless a rule is named in set-resources. mem_mb: MB per job;
# runtime: minutes of wall time (sbatch -t).
default-resources:
  mem_mb: 4000
  runtime: 60
  # slurm_partition: "<partition>"   # e.g. cpu
  # slurm_account: "<account>"       # e.g. my_project
  # qos: "<qos>"

# Threads per job become --cpus-per-task; every rule passes its thread count to torch and OpenCV.
set-threads:
  preprocess: 4
  precompute_flow: 8
  pretrain_contrastive: 8
  embed_frames: 4
  train_model: 8          # data-loading workers of the GPU training job
  evaluate_model: 4       # predicts and scores the validation and test splits of one (variant, seed)
  evaluate_model_seeds_0_1_2: 4   # the same rule for the variants with seeds [0, 1, 2] of their own (config.yaml)
  predict_uncertainty: 8  # K = 10 MC-dropout passes over the validation and test scans of one (variant, seed) (CPU)
  calibrate_uncertainty: 4  # estimator comparison over the seeds, then every seed's tau1, tau2 (one variant)
  apply_best_model: 8     # select, predict the raw held-out scans, export and score one variant
  # Every benchmark takes all --cores of a local run (threads: workflow.cores). Under SLURM the
  # submitting Snakemake has no --cores (sbatch would get 1 CPU) while the job's own Snakemake has
  # all the node's cores (its srun would ask for them and fail): each one must be named here.
  benchmark_machine_speed: 2
  benchmark_metrics: 2
  benchmark_estimators: 2
  benchmark_sequence_scaling: 2
  benchmark_streaming: 2  # the 2-core laptop reference: keep it at 2 to compare with it

# Per-rule resources (sizes for TUS-REC2024: 50 subjects x 24 scans, 480 x 640 frames).
# gpu: number of GPUs (sbatch --gpus); add `gpu_model: "a100"` to ask for a model
# (--gpus=a100:1), and a GPU partition here when your site keeps GPUs in their own partition.
set-resources:
  simulate_dataset:
    mem_mb: 4000
    runtime: 60
  validate_dataset:
    mem_mb: 8000
    runtime: 60
  preprocess:
    mem_mb: 16000
    runtime: 120
  precompute_flow:
    mem_mb: 16000
    runtime: 240
  pretrain_contrastive:
    gpu: 1
    mem_mb: 32000
    runtime: 240
    # slurm_partition: "<gpu partition>"
  embed_frames:
    gpu: 1
    mem_mb: 16000
    runtime: 120
    # slurm_partition: "<gpu partition>"
  train_model:
    gpu: 1
    mem_mb: 64000
    runtime: 1440         # 24 h: the longest paper-scale training of one variant and seed
    # slurm_partition: "<gpu partition>"
    # gpu_model: "<a100|h100|...>"
  evaluate_model:         # prediction of two splits (was 4 h each on the GPU) + scoring (2 h)
    gpu: 1
    mem_mb: 32000
    runtime: 600
    # slurm_partition: "<gpu partition>"
  # One evaluate rule per distinct seed list (ultrasodm.training.plan.ModelsPlan.seed_groups): with
  # variants of their own seeds (config/config.yaml's comparison rows) the rule of that list is
  # named after it; config/tusrec2024.yaml gives every row the same seeds, hence one evaluate_model.
  evaluate_model_seeds_0_1_2:
    gpu: 1
    mem_mb: 32000
    runtime: 600
    # slurm_partition: "<gpu partition>"
  predict_uncertainty:    # MC-dropout prediction of two splits (one variant and seed)
    mem_mb: 32000
    runtime: 720
  calibrate_uncertainty:  # estimators compared on every seed's frames + calibration of every seed
    mem_mb: 32000
    runtime: 120
  apply_best_model:       # prediction (8 h) + export (4 h) + scoring (4 h) of one variant
    mem_mb: 32000
    runtime: 960
  benchmark_sequence_scaling:
    mem_mb: 8000
    runtime: 30
  benchmark_streaming:
    mem_mb: 8000
    runtime: 30
