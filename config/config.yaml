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
  min_frames: 16                   # scans shorter than this are invalid (>= the longest window)
  rotation_tol: 0.01               # largest |R^T R - I| accepted for a tracker pose

simulate:
  seed: 2024
  n_subjects: 18                   # 12 train, 6 val (split below; val calibrates the HITL layer)
  test_subjects: 32                # held out: rendered from test_seed, scored once (split.test_subjects: held_out); 16 -> 32: docs/experiments.md
  test_seed: 90125
  scans_per_subject: 4
  protocol_design: paired           # a subject: one arm, both planes, each in both directions (unconfounded direction)
  n_frames: 120
  image_size: [120, 160]           # H, W rendered (S rescaled from 480 x 640)
  landmarks_per_scan: 20
  speed_mm_per_frame: [0.4, 0.6]   # sweep speed along the skin (min, max)
  tremor_deg: 0.03                 # physiological tremor, all six DoF: ~50 um RMS at 8-12 Hz
  tremor_mm: 0.06                  #   (peaks; sources in docs/simulator.md and simulate/config.py)
  tremor_hz: [8.0, 12.0]           #   above the 10 Hz Nyquist rate of 20 frames/s: aliased
  wobble_deg: 1.0                  # slow wobble of the hand below 1 Hz
  wobble_mm: 0.5
  wobble_hz: [0.1, 1.0]
  lean_deg: [2.0, 4.0]             # drag tilt into the direction of travel (per sweep, from this range)
  habit_tilt_deg: [8.0, 12.0]      # habitual tilt towards the elbow, not flipping with the direction
  lean_lag_s: 0.3                  # the lean follows the signed velocity with this lag
  bone_rise: [0.6, 0.9]            # along the arm: bones (and muscle) shallower towards the wrist, per 150 mm
  tendon_echo: [0.6, 1.0]          #   and muscle brighter (tendons), log-amplitude per 100 mm
  consistent_pennation: true       #   and muscle fibres tilted the same anatomical way in every arm
  path_length_mm: 250.0            # C / S paths laid out over a real sweep's length; each sweep runs along a stretch
  reversals_per_100_frames: 1.0    # short back-and-forth segments
  events: {rapid_motion: 0.5, poor_contact: 0.5, gain: 0.5, slip: 0.5}   # expected per 100 frames
  tracker_noise_mm: 0.1            # 0: stored poses are the exact render poses
  psf_fwhm_mm: [0.4, 0.8, 1.5]     # axial, lateral, elevational (speckle decorrelation)
  dynamic_range_db: 55

split:                             # 9 folds of 2 subjects: 12 train, 6 val; the test split is the held-out subjects
  n_folds: 9                       # (tusrec2024.yaml: the baselines' 5 folds, fold 4 the test split)
  seed: 4
  train_folds: [0, 1, 2, 3, 4, 5]
  val_folds: [6, 7, 8]             # 24 scans: the conformal trajectory intervals need >= 9 (90 %), and more subjects than 2
  test_folds: []
  test_subjects: held_out
  cross_validate: false            # true (test_subjects: folds): every fold tests in turn (rules/crossval.smk)
  cross_validate_folds: null       # the folds that take the test role (null: all)

preprocess:
  image_size: [64, 80]             # H, W at model resolution

flow:
  method: dis                      # dis | farneback
  dis_preset: medium               # ultrafast | fast | medium (ultrafast/fast fail at <= 160 px)
  dis_finest_scale: 0              # full-resolution DIS: sub-pixel motion at 64 x 80 (~2.6 ms/pair)

learnability:                      # no network: label audit, ceilings, linear probe, decorrelation (rules/learnability.smk)
  fit_split: train
  eval_split: val
  compare_split: test              # the ceilings (probe included) also on test, to read the networks against
  context: 2                       # +-2 pairs averaged into the window features (a 5-pair window; networks see 6): probe_window
  direction_context: 15            # the criterion probe also averages its signed cues over +-15 pairs (1.5 s: the Per direction)
  per_plane: true                  # one criterion probe per plane (Par / Per)
  ridge_alpha: 0.01
  smooth_frames: 9
  pass_ratio: 0.5                  # probe FD <= 0.5 x no-motion FD, Par and Per separately
  decorrelation: {max_lag: 8, bin_mm: 0.25, max_mm: 3.0}

contrastive:                       # frame encoder f_phi, triplet loss (paper Eq. triplet)
  embedding_dim: 32
  width: 16
  delta: 2                         # positives |a-p| <= 2 frames (authors' code)
  delta_neg: 4                     # negatives |a-n| >= 4 frames (Delta, authors' code)
  margin: 0.2                      # alpha
  steps: 400                       # ~40 s on one thread at 64 x 80
  batch_size: 32
  lr: 0.001
  weight_decay: 1.0e-5
  seed: 0
  eval_every: 50
  eval_triplets: 512

grouping:                          # DBSCAN motion groups and the motion-phase check
  eps: 0.5                         # tau_sim (authors' code); unit embeddings: cosine >= 0.875
  min_samples: 2
  phase_smooth: 5
  phase_speed_frac: 0.3
  figure_scan: null                # null: the test scan whose true phases are most mixed

tracking:
  uri: sqlite:///results/mlflow/mlflow.db
  artifact_root: results/mlflow/artifacts
  experiment: ultrasodm-synthetic

seeds: [0, 1, 2, 3, 4]              # training seeds of every variant without its own list (the buildup rows)

training:                          # shared by every variant; sized for ~40 s per training run on 1 CPU thread
  epochs: 5
  steps_per_epoch: 50              # fixed step counts (never wall-clock): same config => same numbers
  batch_size: 8
  curriculum: {start: 3, end: 7}   # window length (frames) grows 3 -> 7 over the epochs
  lr: 4.0e-3                       # AdamW; 250 steps want a high rate (the authors: 1e-4 over far more); 2e-3 -> 4e-3: val GPE UltrasODM 0.43 -> 0.49
  val_windows: 32
  weight_decay: 1.0e-5
  schedule: cosine
  grad_clip: 1.0
  loss: {point: 1.0, velocity: 1.0, corr: 1.0, mse: 1.0}
  architecture:
    dim: 32
    flow_context: 0                # per-pair flow (the paper); config/ablations/flow_history.yaml adds the 31-pair context as a row
    efficientnet: {width_mult: 0.25, depth_mult: 0.25, out_stride: 16}   # B1 = 1.0 / 1.1 (GPU config)
    mamba: {n_layers: 1, d_state: 8, expand: 2}
    sampling: {tokens: 8, k: 4, tau_grad: 1.0}
  predict: {stride: 6}             # each pair in one window of 7 (stride 3, two windows: val DE within 0.03 mm, twice the time)

variants:                          # every variant is trained and evaluated for each of its seeds; rows in this order
  # label: its name in tables, figures and MLflow; role: comparison | buildup | full | ablation | extra
  # (bar colour, MLflow tag); colour: its line colour; stages: extra stages it gets (uncertainty: the
  # HITL layer; streaming: the streaming benchmark). config/README.md, section variants; the
  # evidence behind the defaults: docs/experiments.md.
  # The ablation: every row with a `parent` adds one factor to it, named in `changes` (the spec keys
  # in which the two differ; checked when the workflow starts), and reports/tables/ablation_effects
  # pairs its test scans with its parent's, seed by seed. The paper's chain (its Ablation Study):
  # Baseline -> + Optical flow -> + Mamba -> UltrasODM (+HITL), here split into one factor per row.
  # The buildup rows train 5 seeds (the effects' confidence intervals), the FPS / NPS ablations 3;
  # Table 1's comparison methods one (the budget; three as the paper: config/ablations/comparison_seeds.yaml).
  linear:
    description: "Linear: constant motion, the training set's mean local transform (no network)"
    label: Linear
    role: comparison
    colour: "#7f7f7f"
    model: constant_motion
    seeds: [0]
  cnn_of:
    description: "CNN-OF: a small CNN on a frame pair plus its optical flow"
    label: CNN-OF
    role: comparison
    colour: "#8c564b"
    components: {encoder: cnn, flow: input, tokens: pool}
    seeds: [0]
  dc2net:
    description: "DC2-Net (Guo et al. 2022): ResNet, self-attention context, margin-ranking contrastive loss"
    label: DC2-Net
    role: comparison
    colour: "#e377c2"
    components: {encoder: resnet, tokens: pool, temporal: attention}
    loss: {ranking: 0.1}
    lr: 1.0e-3                     # its own rate (chosen on validation GPE; docs/experiments.md)
    seeds: [0]
  ultrasom:
    description: "UltrasOM (Sun et al. 2025): optical-flow stream, video patch embedding, bidirectional Mamba"
    label: UltrasOM
    role: comparison
    colour: "#bcbd22"
    components: {encoder: efficientnet, flow: blend, tokens: patch, temporal: bi_mamba}
    seeds: [0]
  baseline:
    description: "EfficientNet baseline on frame pairs"
    label: Baseline (EfficientNet)
    role: buildup
    colour: "#1f77b4"
    components: {encoder: efficientnet, tokens: pool}
  flow:
    description: "+ optical flow: each pair's flow through a flow encoder, attention-blended with the image features"
    label: + Optical flow
    role: buildup
    colour: "#17becf"
    components: {encoder: efficientnet, flow: blend, tokens: pool}
    parent: baseline
    changes: [components.flow]
  flow_mamba:
    description: "+ Inner Mamba: a causal Mamba over the window's pairs, on the same pooled tokens as its parent"
    label: + Optical flow + Mamba
    role: buildup
    colour: "#9467bd"
    components: {encoder: efficientnet, flow: blend, tokens: pool, temporal: inner_mamba}
    parent: flow
    changes: [components.temporal]
  flow_mamba_long:                 # the drift claim: the same network, its Mamba state over the whole scan
    description: "Long context: the Inner-Mamba row trained on 32-frame windows and predicting each scan in one causal pass"
    label: + Mamba, whole-scan context
    role: ablation
    colour: "#c5b0d5"
    components: {encoder: efficientnet, flow: blend, tokens: pool, temporal: inner_mamba}
    architecture: {time_positions: scan}   # a pair's time index is its place in the scan, in training and prediction
    training:                      # 2 windows of 31 pairs a step: about the pairs of 8 windows of 6
      curriculum: {start: 32, end: 32}
      batch_size: 2
      predict: {window: scan}
    parent: flow_mamba             # one factor, the temporal context, in the four keys it takes
    changes: [training.curriculum, training.batch_size, training.predict, architecture.time_positions]
  dual_stream:                     # the streams sample patch tokens: both in one row
    description: "+ Dual Mamba: patch tokens, FPS + NPS streams, Dual Mamba, gate and cross-attention"
    label: + Dual Mamba (FPS + NPS)
    role: buildup
    colour: "#8c6d31"
    components: {encoder: efficientnet, flow: blend, tokens: patch, temporal: inner_mamba, streams: [fps, nps]}
    parent: flow_mamba
    changes: [components.tokens, components.streams]
  ultrasodm:
    description: "UltrasODM: + contrastive priors (frame embeddings and DBSCAN motion-group changes added to the tokens)"
    label: UltrasODM
    role: full
    colour: "#d62728"
    stages: [uncertainty, streaming]
    components: {encoder: efficientnet, flow: blend, tokens: patch, priors: true, temporal: inner_mamba, streams: [fps, nps]}
    parent: dual_stream
    changes: [components.priors]
  ultrasodm_uw:                    # the paper's "UltrasODM (+HITL)" row: uncertain frames weigh less
    description: "UltrasODM + uncertainty weighting: each pair's loss weighted by 1 / (1 + sigma^2 / s0) from MC dropout"
    label: UltrasODM (+HITL weighting)
    role: buildup
    colour: "#ff9896"
    components: {encoder: efficientnet, flow: blend, tokens: patch, priors: true, temporal: inner_mamba, streams: [fps, nps]}
    uncertainty_weighting: true
    parent: ultrasodm
    changes: [uncertainty_weighting]
  ultrasodm_fps_only:
    description: "UltrasODM ablation: global (FPS) stream only"
    label: UltrasODM, FPS only
    role: ablation
    colour: "#ff7f0e"
    components: {encoder: efficientnet, flow: blend, tokens: patch, priors: true, temporal: inner_mamba, streams: [fps]}
    parent: ultrasodm
    changes: [components.streams]
    seeds: [0, 1, 2]
  ultrasodm_nps_only:
    description: "UltrasODM ablation: local (NPS) stream only"
    label: UltrasODM, NPS only
    role: ablation
    colour: "#2ca02c"
    components: {encoder: efficientnet, flow: blend, tokens: patch, priors: true, temporal: inner_mamba, streams: [nps]}
    parent: ultrasodm
    changes: [components.streams]
    seeds: [0, 1, 2]

ablation:                          # reports/tables/ablation_effects (every row with a parent, against it)
  metrics: [DE, FD, FDR, HD, GPE_score]
  contrasts: [[ultrasodm_uw, baseline], [ultrasodm, baseline]]   # the paper's relative improvements (its +HITL row)
  drift_variants: [flow_mamba, flow_mamba_long]   # reports/figures/drift_curves: the drift claim
  paper:                           # its Table 2: UltrasODM (+HITL) 3.93 / 0.223 / 7.14 against 4.47 / 0.263 / 7.94
    variant: ultrasodm_uw
    reference: baseline
    relative: {DE: -12.1, FDR: -15.2, HD: -10.1}
  bootstrap: 10000                 # subject-cluster resamples
  confidence: 0.95
  seed: 0
  max_ci_width: {DE: 1.0, GPE_score: 0.06}   # the targets (32 test subjects: DE missed on 6 of 8 steps; docs/experiments.md)

evaluation:
  drift_points: reference          # reference: centre, (1,1), (W,1) averaged; centre: centre only
  rate_denominator: path           # path: ground-truth path length; straight: distance from frame 0
  chunk_frames: 8                  # frames per DDF chunk in the TUS-REC metrics (memory bound; same numbers, 2.4x faster than 2)

uncertainty:
  seeds: [0, 1, 2]                 # the HITL layer's training seeds (of ultrasodm's five)
  k: 10                            # MC-dropout passes per frame (the paper's K)
  seed: 0                          # seed of the dropout masks
  passes_per_call: null            # MC passes batched into one forward call (null: all K)
  calibration:
    rule: sensitivity              # isotonic: tied to per-frame error; quantile: sigma^2 alert budget;
                                   # sensitivity: flag target_sensitivity of the bad validation frames;
                                   # false_alarm: at most false_alarm_rates of the event-free frames flagged
    false_alarm_rates: [0.05, 0.01]  # caution / critical under rule false_alarm
    sigma2_quantiles: [0.8, 0.95]  # tau1, tau2 under rule quantile
    target_sensitivity: 0.8        # under rule sensitivity
    acceptable_error_mm: null      # null: the quantile below of validation per-frame errors
    critical_error_mm: null
    acceptable_error_quantile: 0.8
    critical_error_quantile: 0.95
    n_bins: 10                     # reliability-plot bins (equal count)
  intervals:                       # conformal intervals of each scan's FD and DE (ultrasodm.uncertainty.conformal)
    alpha: 0.1                     # 90 % intervals [0, q u], q from the validation scans
    large_quantile: 0.75           # adaptivity: the scans above this error quantile should get the widest intervals
  weighting:                       # uncertainty-weighted training (variants with uncertainty_weighting: true)
    passes: 4
    s0: null                       # sigma^2 scale of w = 1/(1 + sigma^2/s0); null: batch median
  heteroscedastic:                 # variants with heteroscedastic: true (config/ablations/heteroscedastic.yaml)
    nll_weight: 1.0                # weight of the Gaussian NLL of the predicted variance (mean detached)
  estimators:                      # compared on the same frames (ultrasodm.uncertainty.estimators)
    candidates: [mc_dropout, ensemble, heteroscedastic, combined, error_model, acquisition]   # those a variant can give
                                   # (the head and combined: only a heteroscedastic variant,
                                   # config/ablations/heteroscedastic.yaml; acquisition: synthetic data,
                                   # scored beside the others and naming the prompts' causes, never gating)
    select: auroc_worst            # VALIDATION criterion choosing the gate's (label-free) estimator: auroc_worst | spearman | auroc_flag
    error_model:                   # the label-free learned error model (ultrasodm.uncertainty.error_model)
      folds: 6                     # subject folds of validation's out-of-fold scores
      context_windows: [5, 15, 45] # causal means of the features over these frames (and since the scan's start)
      max_iter: 100                # gradient-boosted trees of log(local error); 100 x 7 leaves beat 200 x 15 (val, out-of-fold)
      learning_rate: 0.05
      max_leaf_nodes: 7
      min_samples_leaf: 40
      l2_regularization: 0.0
      seed: 0
    acquisition:                   # the acquisition-failure classifier (ultrasodm.uncertainty.acquisition)
      C: 1.0                       # inverse L2 strength of its logistic regression (fitted on train)
      spline_knots: 4              # each diagnostic through a cubic B-spline basis (0: linear; docs/experiments.md)
      hold_probability: 0.5        # the held baseline leaves out frames the first stage gives P(event) >= this
      hold_folds: 6                # subject folds of the first stage's out-of-fold scores (the second stage's training)
      seed: 0
    worst_quantile: 0.9            # auroc_worst: frames above this error quantile (the worst decile)
  targets:                         # reports/tables/uncertainty_targets.csv: met / missed, by how much
    auroc_worst: 0.85
    gate_sensitivity: 0.8          # share of frames above the acceptable error that the gate flags
    gate_flagged_share: 0.25       # ... while flagging at most this share of all frames
    selective_risk: 0.6            # mean error of the frames called safe / that of all frames, at most
    interval_coverage: [0.85, 0.95]  # test scans in their 90 % FD / DE interval
    interval_adaptivity: 0.5       # top-quarter error scans in the widest quarter of intervals, at least
    prompt_accuracy: 0.8           # gated prompts matching the injected events
    false_prompt_rate: 0.05        # event-free frames prompted, at most

hitl:
  prompts:                         # operator prompts (ultrasodm.hitl.prompts)
    generator: learned             # learned: the acquisition file's cause stage names the cause | rules: the rules below
    gate: acquisition              # which frames are prompted: acquisition (the cascade's P(failure)) | gate (the error gate's levels)
    false_alarm_rates: [0.05, 0.01]  # the acquisition prompt gate: event-free validation frames prompted (caution / critical), at most
    history: 30                    # frames in the causal baseline of the diagnostics
    contact_asymmetry: 0.2         # |log change of left half - log change of right half|
    contact_brightness_ratio: 0.95 # ... and the frame darker than its baseline
    blur_sharpness_ratio: 0.5
    slip_dx_mm: 1.2                # mm/frame
    fast_speed_ratio: 2.0
    fast_elevational_decorrelation: 0.3   # a flagged frame, no other cause: its motion-compensated decorrelation (chosen on val)
  saliency:
    n_examples: 4                  # example frames in reports/figures/saliency_examples
    ig_steps: 16                   # integrated-gradients steps
  reacquisition:
    random_control: true           # also re-render as many randomly chosen frames (a control)
    max_scans: 16                  # test scans re-rendered (evenly spread; 64 would cost ~7 min a seed)

apply:                             # best seed per variant -> raw held-out scans -> TUS-REC DDF export -> scores
  split: test                      # the held-out split applied to (its subjects from split.json)
  variants: [baseline, ultrasodm]  # the submission path end to end; the tables score every row already
  select_metric: final_score       # validation-split metric choosing the seed (*_score: highest; errors: lowest)
  uncertainty: true                # MC-dropout sigma^2 (+ gate levels) for variants with stages: [uncertainty]
  compression: lzf                 # HDF5 filter of a kept export's GP/LP: none | lzf | gzip (with byte shuffle)
  keep_exports: false              # false: the DDF files are deleted once scored (~15 MB per synthetic scan)

performance:                       # benchmarks of rules/performance.smk
  scaling_lengths: [64, 128, 256, 512, 1024, 2048, 4096]   # sequence lengths (frames) of the scaling benchmark
  scaling_repeats: 3               # timed repeats per length (median reported)
  streaming_max_frames: 200        # frames streamed in the streaming benchmark
  streaming_engine: onnxruntime    # torch | torchscript | onnxruntime (docs/streaming_options.md)
  streaming_compare_engines: [torch]   # streamed beside it in the same run
  metrics_scan_frames: 1600        # the TUS-REC metrics benchmark scores a scan this long ...
  metrics_image_size: [480, 640]   # ... at this frame size (TUS-REC2025 scans: ~1600 frames)

report:                            # tables and figures of reports/ (ultrasodm.reporting)
  ablation_metrics: [DE, FD, HD]   # columns of reports/figures/ablation (Table 2 / TUS-REC keys)
  trajectory:                      # reports/figures/trajectories: GT vs prediction in 3-D
    variants: [baseline, flow, ultrasodm]
    n_scans: 3                     # test scans drawn, evenly spread over the sorted keys
    scans: null                    # or explicit scan keys
    seed: null                     # training seed whose predictions are drawn (null: the first)
    equal_axes: false              # true: same mm per unit on x, y, z
  safety_loop:                     # reports/figures/safety_loop (first uncertainty variant, first seed)
    scan: null                     # test scan key; null: the one with the most gate levels / flagged frames
    n_examples: 3                  # example frames (critical, caution, safe)
