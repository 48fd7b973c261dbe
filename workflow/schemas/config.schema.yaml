$schema: "https://json-schema.org/draft/2020-12/schema"
description: >
  Configuration of the UltrasODM reproduction. Defaults live here; a key that is not declared
  stops the run before any job starts (additionalProperties: false on every section).
type: object
additionalProperties: false
properties:
  seed: {type: integer, minimum: 0, default: 0, description: "master seed of any random choice not seeded in its own section"}
  device: {type: string, enum: [cpu, cuda, auto], default: cpu, description: "where the networks run: cpu, cuda, or auto (CUDA when available); the default reproduction runs on CPU, config/tusrec2024.yaml takes CUDA when present"}

  data:
    description: "the dataset: where it is, its layout, and what happens to invalid scans; validate_dataset (or `ultrasodm validate ROOT`) checks that files open, frames are uint8 [N,H,W] of one size, tforms [N,4,4] finite with last row (0,0,0,1) and rotations orthonormal within rotation_tol, frame counts agree, N >= min_frames, the calibration CSV is 10 lines, landmarks lie inside the frames, simulator events are codes 0-5; each problem is one line 'path: what is wrong'"
    type: object
    additionalProperties: false
    properties:
      source: {type: string, enum: [synthetic, tusrec], default: synthetic, description: "synthetic: the workflow simulates the dataset into data.root (rule simulate_dataset); tusrec: read real TUS-REC data from data.root"}
      root: {type: string, default: results/data/synthetic, description: "dataset root, in the TUS-REC training layout (frames_transfs/, landmarks/, calib_matrix.csv) or the validation / test layout (frames/, transfs/, landmark(s)/, dataset_keys.h5), detected automatically"}
      name: {type: string, default: synthetic-tusrec, description: "dataset name (an MLflow tag and the report's)"}
      skip_bad_scans: {type: boolean, default: false, description: "true: invalid scans are skipped and listed with their reason in results/validation/report.json; false (default): any invalid scan stops the run, so nothing is dropped silently"}
      min_frames:
        type: integer
        minimum: 2
        default: 16
        description: scans with fewer frames are invalid (must cover the longest training/inference window)
      rotation_tol:
        description: "largest max(abs(R^T R - I)) accepted for the rotation of a tracker pose (measured poses are not exactly orthonormal; corrupted ones are far off)"
        type: number
        exclusiveMinimum: 0
        default: 0.01
    required: [source, root]

  simulate:
    description: "the built-in synthetic dataset (ultrasodm.simulate, rule simulate_dataset, only with data.source synthetic): per-subject forearm phantoms swept along the TUS-REC2024 protocols, with labelled acquisition events (sim_events: 0 none, 1 rapid_motion, 2 poor_contact, 3 gain, 4 slip_left, 5 slip_right), written in the TUS-REC training layout; same seed, same bytes (docs/simulator.md)"
    type: object
    additionalProperties: false
    properties:
      seed: {type: integer, minimum: 0, default: 2024, description: "seed of every random choice of the simulator"}
      n_subjects: {type: integer, minimum: 2, default: 10, description: subjects rendered from seed (the train and validation folds)}
      test_subjects: {type: integer, minimum: 0, default: 0, description: held-out test subjects rendered after them from test_seed (split.test_subjects held_out)}
      test_seed: {type: integer, minimum: 0, default: 90125, description: seed of the held-out test subjects (one no choice has seen)}
      scans_per_subject: {type: integer, minimum: 1, maximum: 24, default: 4, description: "scans per subject, out of the 24 TUS-REC2024 protocols (dealt by protocol_design)"}
      n_frames: {type: integer, minimum: 16, default: 120, description: "frames per scan (20 frames/s)"}
      image_size:
        description: "(H, W) of the rendered frames in pixels; the calibration's S is rescaled so that the frames keep the millimetres of the 480 x 640 TUS-REC frames"
        type: array
        items: {type: integer, minimum: 16}
        minItems: 2
        maxItems: 2
        default: [120, 160]
      landmarks_per_scan: {type: integer, minimum: 0, default: 20, description: "landmarks per scan (pixels on a fascia line, vessel or bone surface, on event-free frames >= 1), for the TUS-REC landmark metrics"}
      speed_mm_per_frame:
        type: array
        items: {type: number, exclusiveMinimum: 0}
        minItems: 2
        maxItems: 2
        default: [0.4, 0.6]
        description: range of the sweeps' speed along the skin, mm per frame (min, max)
      tremor_deg: {type: number, minimum: 0, default: 0.03, description: physiological tremor peak amplitude of the rotations (deg)}
      tremor_mm: {type: number, minimum: 0, default: 0.06, description: physiological tremor peak amplitude of the translations (mm; SD is half)}
      tremor_hz:
        type: array
        items: {type: number, exclusiveMinimum: 0, maximum: 50}
        minItems: 2
        maxItems: 2
        default: [8.0, 12.0]
        description: tremor band (Hz); above 10 Hz (half the frame rate) it is synthesised finer and aliased
      wobble_deg: {type: number, minimum: 0, default: 1.0, description: slow hand wobble peak amplitude of the rotations (deg)}
      wobble_mm: {type: number, minimum: 0, default: 0.5, description: slow hand wobble peak amplitude of the translations (mm)}
      wobble_hz:
        description: "frequency band of the slow hand wobble (Hz)"
        type: array
        items: {type: number, exclusiveMinimum: 0, maximum: 10}
        minItems: 2
        maxItems: 2
        default: [0.1, 1.0]
      lean_deg:
        type: array
        items: {type: number, minimum: 0, maximum: 20}
        minItems: 2
        maxItems: 2
        default: [2.0, 4.0]
        description: range of the per-sweep drag tilt into the direction of travel (deg); [0, 0] = none
      habit_tilt_deg:
        description: "range of the per-sweep habitual tilt towards the elbow (deg); unlike the drag tilt it does not flip with the direction, so the speckle drifts axially by speed x sin(tilt) with the sign of travel (the direction cue of Per sweeps); [0, 0] = upright"
        type: array
        items: {type: number, minimum: 0, maximum: 30}
        minItems: 2
        maxItems: 2
        default: [8.0, 12.0]
      lean_lag_s: {type: number, exclusiveMinimum: 0, default: 0.3, description: lag of the lean behind the signed sweep velocity (s)}
      bone_rise:
        type: array
        items: {type: number, minimum: 0, maximum: 1.5}
        minItems: 2
        maxItems: 2
        default: [0.6, 0.9]
        description: per-subject relative decrease of the bones' and compartments' depth per 150 mm towards the wrist
      tendon_echo:
        type: array
        items: {type: number, minimum: 0, maximum: 3}
        minItems: 2
        maxItems: 2
        default: [0.6, 1.0]
        description: per-subject log-amplitude rise of the muscle echo per 100 mm towards the wrist (muscle to tendon)
      consistent_pennation: {type: boolean, default: true, description: muscle fibres tilt the same anatomical way in every arm (false = random senses)}
      protocol_design:
        description: "how the 24 TUS-REC2024 protocols are dealt to subjects; paired: one arm per subject (arms alternate), both planes, each in both directions, so that within a subject only the direction of travel tells a DtP scan from its PtD partner; half_fraction: the earlier design, where within a subject the arm decided each plane's direction (a spurious cue; docs/experiments.md)"
        type: string
        enum: [paired, half_fraction]
        default: paired
      path_length_mm:
        type: number
        minimum: 0
        default: 250.0
        description: nominal length of a real sweep (mm) over which C and S paths are laid out; a sweep runs along a random stretch of it; 0 = the path is fitted to the sweep itself (the earlier simulator)
      reversals_per_100_frames: {type: number, minimum: 0, default: 1.0, description: "expected short back-and-forth segments per 100 frames (the speed goes negative and back over 6-14 frames; not an event)"}
      events:
        type: object
        additionalProperties: false
        description: expected number of each injected event per 100 frames
        default: {rapid_motion: 0.5, poor_contact: 0.5, gain: 0.5, slip: 0.5}
        properties:
          rapid_motion: {type: number, minimum: 0, default: 0.5, description: "rapid motion per 100 frames: x3-5 speed and motion-blurred frames, for 5-15 frames"}
          poor_contact: {type: number, minimum: 0, default: 0.5, description: "poor contact per 100 frames: a lateral wedge of the fan goes dark, for 8-20 frames"}
          gain: {type: number, minimum: 0, default: 0.5, description: "gain changes per 100 frames: brightness x0.6-0.8 or x1.2-1.4, for 10-30 frames"}
          slip: {type: number, minimum: 0, default: 0.5, description: "lateral slips per 100 frames: a 2-5 mm jump to the image's left or right over 2 frames (1.5 was tried for the learned prompts: docs/experiments.md, prompts)"}
      tracker_noise_mm: {type: number, minimum: 0, default: 0.1, description: "RMS noise of the stored tracker poses (mm; the same size of rotation at 100 mm); 0 makes the stored poses the exact render poses"}
      psf_fwhm_mm:
        description: "point-spread function FWHM (axial, lateral, elevational) in mm; the elevational width sets how fast speckle decorrelates with out-of-plane motion"
        type: array
        items: {type: number, exclusiveMinimum: 0}
        minItems: 3
        maxItems: 3
        default: [0.4, 0.8, 1.5]
      dynamic_range_db: {type: number, minimum: 20, maximum: 100, default: 55, description: "log-compression range of the B-mode frames (dB)"}

  split:
    description: "subject-level folds as the TUS-REC2024 baseline's partition_by_ratio: the sorted subject folders are shuffled with Python's random.Random(seed) and cut into n_folds consecutive folds (sizes differ by at most one); every subject folder found counts, so skipping a scan never reshuffles the folds; output results/splits/split.json"
    type: object
    additionalProperties: false
    properties:
      n_folds: {type: integer, minimum: 3, default: 5, description: "number of folds, at most the number of subjects (5: the TUS-REC2024 baselines' folds, tusrec2024.yaml; config.yaml cuts its 14 subjects into 7 folds of 2: 12 train, 2 val, the test subjects held out)"}
      seed: {type: integer, minimum: 0, default: 4, description: "shuffle seed of the folds (4: the TUS-REC2024 baselines')"}
      train_folds: {type: array, items: {type: integer, minimum: 0}, default: [0, 1, 2], description: "folds whose subjects train (the pose networks, the contrastive encoder, the acquisition classifier)"}
      val_folds: {type: array, items: {type: integer, minimum: 0}, default: [3], description: "folds whose subjects validate: model and seed selection, the gate's calibration, the choice of the uncertainty estimator"}
      test_folds: {type: array, items: {type: integer, minimum: 0}, default: [4], description: "folds whose subjects test (every reported number) when test_subjects is folds; disjoint from the train and validation folds; [] with held-out test subjects"}
      test_subjects:
        type: string
        enum: [folds, held_out]
        default: folds
        description: "folds: test_folds are the test split; held_out: the subjects the simulator rendered from simulate.test_seed are (test_folds: [])"
      cross_validate: {type: boolean, default: false, description: "true: the data and models stages run again once per fold of cross_validate_folds, each fold taking the test role in turn with every role shifted by the same number of folds (rules/crossval.smk: results/crossval/fold<k>/, MLflow experiment <experiment>-crossval-fold<k>); reports/tables/crossval_*: mean (SD) over folds and seeds. Needs test_subjects: folds and one test fold"}
      cross_validate_folds:
        type: [array, "null"]
        items: {type: integer, minimum: 0}
        default: null
        description: "the folds that take the test role in turn under cross_validate (null: every fold)"

  preprocess:
    description: "the per-split cache at model resolution (rule preprocess: results/cache/{split}.h5)"
    type: object
    additionalProperties: false
    properties:
      image_size:
        description: "(H, W) in pixels of the cached frames the networks read (resized with cv2.INTER_AREA; S is rescaled, the original S and image size are kept for the metrics)"
        type: array
        items: {type: integer, minimum: 16}
        minItems: 2
        maxItems: 2
        default: [64, 80]

  flow:
    description: "dense optical flow between consecutive frames (rule precompute_flow: results/flow/{split}.h5, float16, model-resolution pixels, from frame i-1 to frame i)"
    type: object
    additionalProperties: false
    properties:
      method: {type: string, enum: [dis, farneback], default: dis, description: "dis (OpenCV DIS) or farneback (OpenCV Farneback with its sample parameters)"}
      dis_preset: {type: string, enum: [ultrafast, fast, medium], default: medium, description: "DIS preset (ultrafast, fast, medium)"}
      dis_finest_scale:
        description: "DIS pyramid level to stop at: 0 = full resolution, needed for sub-pixel motion at 64 x 80 (mean error 0.01-0.03 px against 0.05-0.09 px at level 1, ~2.6 ms per pair); null = the preset's own (1, half resolution, ~4x cheaper, fine at 240 x 320)"
        type: [integer, "null"]
        minimum: 0
        default: 0

  learnability:
    description: "the learnability stage (rule assess_learnability, ultrasodm.learnability): before any network, can the poses be read from these frames? No training; reports/tables/learnability.{csv,md} (sections audit, ceilings, probe, decorrelation, criterion, compare) and reports/figures/learnability.png; the probe_network row is probe_window given also training.architecture.flow_context's causal context"
    type: object
    additionalProperties: false
    default: {}
    properties:
      fit_split: {type: string, enum: [train, val, test], default: train, description: split the linear probe is fit on}
      eval_split: {type: string, enum: [train, val, test], default: val, description: "split the ceilings, probe and criterion are measured on"}
      compare_split:
        type: [string, "null"]
        enum: [train, val, test, null]
        default: test
        description: a second split the ceilings (probe included) are also reported on, to read the networks' results against; null = none
      context: {type: integer, minimum: 0, default: 2, description: "pairs on each side averaged into the probe's window features (the probe_window row sees only these: about the networks' 7-frame window)"}
      direction_context: {type: [integer, "null"], minimum: 0, default: 15, description: "pairs on each side over which the criterion probe also averages its signed cues (the direction of a Per sweep needs ~1.5 s); null: context only"}
      per_plane: {type: boolean, default: true, description: one criterion probe per scanning plane (Par / Per); probe_window stays pooled}
      ridge_alpha: {type: number, exclusiveMinimum: 0, default: 0.01, description: ridge penalty per sample on standardised features}
      smooth_frames: {type: integer, minimum: 1, default: 9, description: moving-average width of the smoothed ground-truth ceiling}
      pass_ratio: {type: number, exclusiveMinimum: 0, default: 0.5, description: "the criterion: probe FD <= pass_ratio x no-motion FD, for Par and for Per scans"}
      decorrelation:
        description: "frame lags and displacement bins of the decorrelation curve (1 - NCC against elevational displacement, model resolution)"
        type: object
        additionalProperties: false
        default: {}
        properties:
          max_lag: {type: integer, minimum: 1, default: 8, description: frame lags of the decorrelation pairs}
          bin_mm: {type: number, exclusiveMinimum: 0, default: 0.25, description: "width of the elevational-displacement bins (mm)"}
          max_mm: {type: number, exclusiveMinimum: 0, default: 3.0, description: "largest elevational displacement binned (mm)"}

  contrastive:
    description: "the frame encoder f_phi of the paper's contrastive frame embedding (rule pretrain_contrastive: trained on the train split, held-out triplet loss on val; results/contrastive/encoder.pt, loss curve results/contrastive/loss.csv)"
    type: object
    additionalProperties: false
    properties:
      embedding_dim: {type: integer, minimum: 2, default: 32, description: "embedding size E (the embeddings are L2-normalised)"}
      width: {type: integer, minimum: 4, multipleOf: 4, default: 16, description: channels of the encoder's first conv block}
      delta: {type: integer, minimum: 1, default: 2, description: "positives: 1 <= |a-p| <= delta frames"}
      delta_neg: {type: integer, minimum: 2, default: 4, description: "negatives: |a-n| >= Delta frames (> delta)"}
      margin: {type: number, exclusiveMinimum: 0, default: 0.2, description: triplet margin alpha}
      steps: {type: integer, minimum: 1, default: 400, description: "optimiser steps (a fixed count, so results do not depend on the machine's speed; ~40 s on one thread at 64 x 80)"}
      batch_size: {type: integer, minimum: 1, default: 32, description: triplets per step}
      lr: {type: number, exclusiveMinimum: 0, default: 0.001, description: "AdamW learning rate"}
      weight_decay: {type: number, minimum: 0, default: 1.0e-5, description: "AdamW weight decay"}
      seed: {type: integer, minimum: 0, default: 0, description: "seed of the weights and of the triplet draws"}
      eval_every: {type: integer, minimum: 0, default: 50, description: held-out triplet loss every n steps (0 = at the end only)}
      eval_triplets: {type: integer, minimum: 1, default: 512, description: "number of fixed held-out triplets"}

  grouping:
    description: "DBSCAN motion groups per scan (rule group_frames: results/groups/{split}.h5, soft priors for the models, never a cut of the sequence) and the check of the paper's claim that they are forward / backward / transition phases (score_motion_phases, plot_embeddings)"
    type: object
    additionalProperties: false
    properties:
      eps: {type: number, exclusiveMinimum: 0, default: 0.5, description: "DBSCAN eps = tau_sim, Euclidean on unit embeddings: d^2 = 2 - 2 cos, so 0.5 links frames with cosine >= 0.875 (the authors' code)"}
      min_samples: {type: integer, minimum: 1, default: 2, description: "DBSCAN min_samples (the authors' code)"}
      phase_smooth: {type: integer, minimum: 1, default: 5, description: moving-average window (frames) of the sweep speed}
      phase_speed_frac: {type: number, minimum: 0, default: 0.3, description: "a frame is a transition when |smoothed speed| <= this x the scan's median |speed|; otherwise forward / backward by the sign of the speed along the main sweep direction (first principal axis of the image centre's path, oriented along the net displacement)"}
      figure_scan: {type: ["string", "null"], default: null, description: "test scan drawn in reports/figures/embeddings.png (null: the test scan whose true phases are most mixed, chosen from the ground truth, not from the groups)"}

  tracking:
    description: "MLflow, a side channel: init_tracking creates the SQLite store and the experiment once (marker results/mlflow/initialised.json, the input of every tracked rule; no rule takes the database as input); one run per trained (variant, seed) named '<variant> seed<seed>', tagged stage=models, rule, variant, seed, label, role, with the config as params (config.<section>.<key>, variant_spec.*), the per-epoch losses, val_ / test_ metrics and artifacts; seeds are compared with the UI's Group by tag variant, not nested parent runs (parallel seed jobs would race to create the parent); other stages' runs are tagged stage (priors, hitl, apply); a tracking failure is one WARNING line in the job's log, never a failed job"
    type: object
    additionalProperties: false
    properties:
      uri: {type: string, default: "sqlite:///results/mlflow/mlflow.db", description: "MLflow tracking store (SQLite, created once by init_tracking); the README's mlflow ui command opens it"}
      artifact_root: {type: string, default: results/mlflow/artifacts, description: "where run artifacts are stored (the experiment's artifact location is <artifact_root>/<experiment>, stored as an absolute path: after moving the project folder the UI shows metrics but not artifacts until you run sqlite3 results/mlflow/mlflow.db \"UPDATE experiments SET artifact_location = replace(artifact_location, '/old/path', '/new/path'); UPDATE runs SET artifact_uri = replace(artifact_uri, '/old/path', '/new/path');\")"}
      experiment: {type: string, default: ultrasodm-synthetic, description: "MLflow experiment name"}
      log_models: {type: boolean, default: true, description: "copy each model.pt into its MLflow run (artifact model/); false where disk is short"}
      view_metrics:
        type: array
        items: {type: string, pattern: "^(val|test)_"}
        minItems: 1
        default: [test_DE, test_FD, test_HD, test_final_score, val_final_score]
        description: "metric columns of the stored comparison view (viewStateShareKey=ablation), sorted by the first"

  seeds:
    description: "training seeds of every variant without its own variants.<name>.seeds: each is trained and evaluated once per seed, and the tables give the mean and SD over them (several seeds: the spread that tells a real difference from noise, docs/experiments.md)"
    type: array
    items: {type: integer, minimum: 0}
    minItems: 1
    default: [0, 1, 2]

  training:
    description: "training and inference settings shared by every variant (ultrasodm.training): fixed step counts (epochs x steps_per_epoch AdamW steps), never wall-clock limits, so the same config gives the same numbers on CPU; a checkpoint after every epoch, so a killed job started again resumes and ends with the weights an uninterrupted run gives; config.yaml sizes a training job at 16-54 s of one thread, config/tusrec2024.yaml has the paper-scale settings"
    type: object
    additionalProperties: false
    default: {}
    properties:
      epochs: {type: integer, minimum: 1, default: 5, description: epochs (a checkpoint after each)}
      steps_per_epoch: {type: integer, minimum: 1, default: 50, description: "optimiser steps per epoch (fixed counts, never wall-clock)"}
      batch_size: {type: integer, minimum: 2, default: 8, description: windows per step (without batch_frames)}
      batch_frames:
        description: "dynamic batching: frames per step; an epoch of window length T takes max(2, batch_frames // T) windows per step (null: batch_size at every length); batch sizes depend on the config only, never on the machine's free memory, so the numbers stay reproducible"
        type: [integer, "null"]
        minimum: 4
        default: null
      curriculum:
        type: object
        additionalProperties: false
        default: {}
        description: window length in frames grows linearly from start (first epoch) to end (last epoch)
        properties:
          start: {type: integer, minimum: 2, default: 3, description: "window length (frames) of the first epoch (the paper's 3)"}
          end: {type: integer, minimum: 2, default: 7, description: "window length (frames) of the last epoch (the paper's 7); also the inference window unless training.predict.window is set"}
      window_stride: {type: integer, minimum: 1, default: 1, description: frames between the starts of training windows}
      lr: {type: number, exclusiveMinimum: 0, default: 5.0e-4, description: "AdamW peak learning rate; config.yaml: 4e-3, chosen on the validation GPE score of the flow variants with the flow context (docs/experiments.md, learning rate); the authors' 1e-4 is for far longer runs (config/tusrec2024.yaml)"}
      weight_decay: {type: number, minimum: 0, default: 1.0e-5, description: "AdamW weight decay (the authors' value)"}
      schedule: {type: string, enum: [cosine, plateau, constant], default: cosine, description: "cosine: warm-up then cosine decay per step; plateau: x factor when the validation loss stalls for patience epochs"}
      warmup_steps: {type: integer, minimum: 0, default: 10, description: "linear warm-up steps of the cosine schedule"}
      min_lr_ratio: {type: number, minimum: 0, maximum: 1, default: 0.05, description: final lr / peak lr of the cosine schedule}
      plateau_factor: {type: number, exclusiveMinimum: 0, exclusiveMaximum: 1, default: 0.5, description: "plateau schedule: factor on the learning rate when the validation loss stalls (the authors')"}
      plateau_patience: {type: integer, minimum: 0, default: 10, description: "plateau schedule: epochs without a better validation loss before the rate drops (the authors')"}
      grad_clip: {type: number, exclusiveMinimum: 0, default: 1.0, description: max global gradient norm}
      mixed_precision: {type: boolean, default: true, description: bfloat16 autocast (CUDA only; CPU runs float32)}
      gradient_checkpointing: {type: boolean, default: true, description: recompute the encoder in backward (CUDA only)}
      num_workers: {type: integer, minimum: 0, default: 0, description: "DataLoader worker processes reading the training windows (0: the trainer's own process); with in_memory: false each worker opens the HDF5 files for itself (ultrasodm.data.lazy)"}
      in_memory: {type: boolean, default: true, description: "load each split into memory (false: read windows from the HDF5 files)"}
      val_windows: {type: integer, minimum: 1, default: 16, description: fixed validation windows (longest length) scored after each epoch}
      loss:
        type: object
        additionalProperties: false
        default: {}
        description: weights of L_total = point L_point + velocity L_velocity + corr L_corr + mse L_MSE + ranking L_rank (ultrasodm.training.losses)
        properties:
          point: {type: number, minimum: 0, default: 1.0, description: "weight of L_point (mm^2): the 4 corners and the centre of the original image mapped by the window's chained predicted vs true transforms"}
          velocity: {type: number, minimum: 0, default: 1.0, description: "weight of L_velocity (mm) on the 6 parameters, angles times a lever arm (the RMS distance of the image's pixels from its centre, ~52 mm for a TUS-REC frame) so radians and millimetres weigh as the displacement they cause"}
          corr: {type: number, minimum: 0, default: 1.0, description: "weight of L_corr (unitless): mean over the 6 parameters of 1 - Pearson r over the batch"}
          mse: {type: number, minimum: 0, default: 1.0, description: "weight of L_MSE (mm^2) on the 6 parameters, angles times the lever arm"}
          ranking: {type: number, minimum: 0, default: 0.0, description: DC2-Net margin ranking term (features of the pairs)}
          ranking_margin: {type: number, minimum: 0, default: 0.2, description: "margin of DC2-Net's margin-ranking term"}
          endpoint: {type: number, minimum: 0, default: 0.0, description: "weight of L_endpoint (mm^2): the point error of the window's chained last frame only; off by default: no gain beyond one seed's noise (docs/experiments.md)"}
          std: {type: number, minimum: 0, default: 0.0, description: "weight of L_std (unitless): squared parameter errors over the training-set SD per parameter; off by default: no gain beyond one seed's noise (docs/experiments.md)"}
      architecture:
        type: object
        additionalProperties: false
        default: {}
        description: sizes of the model components (a variant may override any of them)
        properties:
          dim: {type: integer, minimum: 6, default: 32, description: token width D}
          heads: {type: integer, minimum: 1, default: 4, description: attention heads (must divide dim)}
          patch: {type: integer, minimum: 1, default: 1, description: patch size p on the feature grid}
          head_hidden: {type: integer, minimum: 1, default: 64, description: hidden width of the regressor}
          dropout: {type: number, minimum: 0, maximum: 0.9, default: 0.1, description: regressor dropout (MC-dropout samples it)}
          token_dropout: {type: number, minimum: 0, maximum: 0.9, default: 0.0, description: "dropout on the tokens entering the temporal module, which MC dropout then samples too (the K passes cost K x the temporal part); 0: dropout in the regressor only, since 0.3 did not make sigma^2 track the error better beyond the seed spread (config/ablations/token_dropout.yaml, docs/experiments.md)"}
          flow_context: {type: integer, minimum: 0, default: 0, description: "flow variants: each pair's flow also carries the mean flow of the last flow_context pairs (causal, read from before the window and the same in the streaming predictor; 2 more flow channels, standardised at the flow encoder's input): the ~1.5 s a Per sweep's direction needs (docs/simulator.md, docs/experiments.md); 0: the pair's flow only, as the paper (config.yaml: 0, with the flow_context variant setting 31 as its own row of the ablation)"}
          time_positions: {type: string, enum: [window, scan], default: window, description: "the time index of the tokens' positional encoding: the pair's place in its window, or in the scan (whole-scan rows: training windows and the whole scan then give a pair the same position)"}
          efficientnet:
            type: object
            additionalProperties: false
            default: {}
            description: "torchvision EfficientNet; width 1.0 / depth 1.1 = B1 (1.0 / 1.0 = B0)"
            properties:
              width_mult: {type: number, exclusiveMinimum: 0, default: 0.25, description: "channel multiplier (0.25 for a one-thread CPU training job; 1.0 for B0 / B1)"}
              depth_mult: {type: number, exclusiveMinimum: 0, default: 0.25, description: "layer-count multiplier (0.25 on CPU; 1.0 = B0, 1.1 = B1)"}
              out_stride: {type: integer, enum: [8, 16, 32], default: 16, description: "stride at which the trunk is cut (8, 16 or 32; 16 at 64 x 80 px gives a 4 x 5 token grid)"}
              stochastic_depth: {type: number, minimum: 0, maximum: 1, default: 0.0, description: "stochastic-depth probability of the MBConv blocks (0: none)"}
          resnet:
            type: object
            additionalProperties: false
            default: {}
            description: ResNet-18 layout; base_width 64 = torchvision resnet18
            properties:
              base_width: {type: integer, minimum: 1, default: 16, description: "channels of the first stage (64 = torchvision's resnet18; 16 on CPU)"}
              out_stride: {type: integer, enum: [8, 16, 32], default: 16, description: "stride at which the trunk is cut (8, 16 or 32)"}
          cnn:
            description: "CNN-OF's encoder"
            type: object
            additionalProperties: false
            default: {}
            properties:
              widths: {type: array, items: {type: integer, minimum: 1}, minItems: 1, default: [16, 32, 64, 64], description: "channels of CNN-OF's stride-2 conv layers"}
          flow_encoder:
            description: "the optical-flow encoder of the flow-blend variants"
            type: object
            additionalProperties: false
            default: {}
            properties:
              widths: {type: array, items: {type: integer, minimum: 1}, minItems: 1, default: [8, 16, 32], description: "conv widths of the optical-flow encoder (one stride-2 layer per halving)"}
          mamba:
            description: "every Mamba block (Inner, Dual, bidirectional)"
            type: object
            additionalProperties: false
            default: {}
            properties:
              n_layers: {type: integer, minimum: 1, default: 1, description: "Mamba layers per block"}
              d_state: {type: integer, minimum: 1, default: 8, description: "state size of each Mamba layer"}
              expand: {type: integer, minimum: 1, default: 2, description: "inner-width expansion factor of each Mamba layer"}
          sampling:
            type: object
            additionalProperties: false
            default: {}
            description: FPS / NPS token sampling per frame pair
            properties:
              tokens: {type: integer, minimum: 1, default: 8, description: tokens M per pair in each stream}
              k: {type: integer, minimum: 1, default: 4, description: NPS neighbours per local maximum}
              tau_grad: {type: number, minimum: 0, default: 1.0, description: "R_high threshold, x the frame's mean gradient score"}
      predict:
        type: object
        additionalProperties: false
        default: {}
        description: sliding-window inference over whole scans
        properties:
          window:
            oneOf: [{type: integer, minimum: 2}, {type: "null"}, {const: scan}]
            default: null
            description: "frames per window (null: curriculum.end; scan: one window over the whole scan)"
          stride: {type: integer, minimum: 1, default: 1, description: "frames between inference window starts (a pair in several windows gets their mean); config.yaml: 3, every pair in 2 windows of 7, the same metrics as stride 2 for ~25 % less evaluation time (docs/experiments.md)"}
          batch_size: {type: integer, minimum: 1, default: 16, description: "windows per inference call"}

  variants:
    description: "variant name -> variant settings (ultrasodm.models.variants): every entry is trained for every seed, predicted and evaluated, and its row added to the tables; no variant name is written in the code or the rules; display keys and stages never retrain a model; opt-in entries live in config/ablations/ (README: adding a variant); an overlay drops a row by setting its entry to null"
    type: object
    additionalProperties:
      type: object
      additionalProperties: false
      properties:
        description: {type: string, default: "", description: one line for the report and the MLflow run's description}
        label: {type: [string, "null"], default: null, description: "name in tables, figures and MLflow (null: the variant's key)"}
        role:
          type: string
          enum: [comparison, buildup, full, ablation, extra]
          default: extra
          description: "comparison: an earlier method; buildup: a step of the ablation towards the full model; full: the method (its temporal module is the one the scaling benchmark measures); ablation: the full model with a part removed; extra: anything else. Colours the ablation bars; an MLflow tag"
        colour: {type: [string, "null"], pattern: "^#[0-9a-fA-F]{6}$", default: null, description: "line colour in figures (null: a Dark2 colour, dashed)"}
        order: {type: [number, "null"], default: null, description: "row position in tables and figures (null: the entry's 0-based place in the config); ties keep config order"}
        stages:
          type: array
          items: {type: string, enum: [uncertainty, streaming]}
          uniqueItems: true
          default: []
          description: "extra stages the variant gets: uncertainty (the HITL layer: MC-dropout, calibration, prompts, saliency, reacquisition, gate levels in the apply stage), streaming (the streaming benchmark, first seed)"
        model: {type: string, enum: [network, constant_motion], default: network, description: "network, or constant_motion (the paper's Linear row: every pair moves by the training set's mean local transform, no network)"}
        components:
          description: "the parts the model is built from (ultrasodm.models.variants resolves them; a job reads only the inputs its components need)"
          type: object
          additionalProperties: false
          default: {}
          properties:
            encoder: {type: string, enum: [efficientnet, resnet, cnn], default: efficientnet, description: "encoder of each frame pair: efficientnet, resnet (DC2-Net's ResNet-18 layout) or cnn (CNN-OF's)"}
            flow: {type: string, enum: [none, input, blend], default: none, description: "input: flow as 2 extra encoder channels; blend: flow encoder + attention blend"}
            tokens: {type: string, enum: [pool, patch], default: pool, description: "pool: one token per pair; patch: video patch embedding + 3-D PE"}
            priors: {type: boolean, default: false, description: "add the contrastive motion prior to every token of a pair: W_e[e_{t-1}, e_t, e_t - e_{t-1}] (results/embeddings/) plus a learned vector for the DBSCAN group change (same group / changed / noise, results/groups/)"}
            temporal: {type: string, enum: [none, attention, inner_mamba, bi_mamba], default: none, description: "temporal module over the window: none, attention (self-attention over the window's tokens), inner_mamba (causal over time, per token), bi_mamba (forward + backward Mamba over the space-time sequence)"}
            streams:
              description: "[fps, nps], [fps] or [nps]: FPS / NPS orderings of the tokens, one Mamba per stream (Dual Mamba), a sigmoid gate with both, cross-attention; needs tokens: patch"
              type: array
              items: {type: string, enum: [fps, nps]}
              uniqueItems: true
              default: []
        loss:
          type: object
          additionalProperties: false
          description: overrides of training.loss (same keys, no defaults here)
          properties:
            point: {type: number, minimum: 0, description: "this variant's weight of L_point instead of training.loss.point"}
            velocity: {type: number, minimum: 0, description: "this variant's weight of L_velocity instead of training.loss.velocity"}
            corr: {type: number, minimum: 0, description: "this variant's weight of L_corr instead of training.loss.corr"}
            mse: {type: number, minimum: 0, description: "this variant's weight of L_MSE instead of training.loss.mse"}
            ranking: {type: number, minimum: 0, description: "this variant's weight of the margin-ranking term (dc2net: 0.1)"}
            ranking_margin: {type: number, minimum: 0, description: "this variant's ranking margin instead of training.loss.ranking_margin"}
            endpoint: {type: number, minimum: 0, description: "this variant's weight of L_endpoint instead of training.loss.endpoint"}
            std: {type: number, minimum: 0, description: "this variant's weight of L_std instead of training.loss.std"}
        architecture:
          type: object
          description: overrides of training.architecture (same keys, nested; unknown keys stop the run when the DAG is built)
        lr: {type: [number, "null"], exclusiveMinimum: 0, default: null, description: "this variant's AdamW peak learning rate instead of training.lr (null: the shared rate), on the shared schedule; dc2net: 1e-3, chosen on validation because the shared 4e-3 suits the flow variants (docs/experiments.md)"}
        parent: {type: [string, "null"], default: null, description: "buildup and ablation rows: the variant this row adds one factor to (reports/tables/ablation_effects pairs them scan by scan)"}
        changes:
          type: array
          items: {type: string}
          default: []
          description: "the factor: the resolved-spec keys (dotted, e.g. components.temporal) in which this row differs from its parent; checked when the workflow starts"
        seeds:
          type: [array, "null"]
          items: {type: integer, minimum: 0}
          uniqueItems: true
          minItems: 1
          default: null
          description: "this variant's training seeds (null: the top-level seeds); a child row's seeds must be seeds of its parent"
        training:
          type: object
          additionalProperties: false
          description: "overrides of training for this variant only (how it sees the scans; no defaults here)"
          properties:
            curriculum:
              description: "this variant's window curriculum instead of training.curriculum (e.g. {start: 32, end: 32}: windows of 32 frames throughout)"
              type: object
              additionalProperties: false
              properties:
                start: {type: integer, minimum: 2, description: "window length (frames) of its first epoch"}
                end: {type: integer, minimum: 2, description: "window length (frames) of its last epoch (and its inference window unless its predict.window is set)"}
            batch_size: {type: integer, minimum: 2, description: "its windows per step instead of training.batch_size (e.g. 2 windows of 31 pairs: about the pairs of 8 windows of 6)"}
            batch_frames: {type: [integer, "null"], minimum: 2, description: "its frame budget per step instead of training.batch_frames (null: its batch_size at every length)"}
            window_stride: {type: integer, minimum: 1, description: "frames between the starts of its training windows instead of training.window_stride"}
            predict:
              description: "its sliding-window inference instead of training.predict"
              type: object
              additionalProperties: false
              properties:
                window: {oneOf: [{type: integer, minimum: 2}, {type: "null"}, {const: scan}], description: "frames per inference window (null: its curriculum end; scan: one window over the whole scan, a causal temporal module's state carried from the first pair to the last)"}
                stride: {type: integer, minimum: 1, description: "frames between its inference window starts"}
                batch_size: {type: integer, minimum: 1, description: "its windows per inference call"}
        uncertainty_weighting: {type: boolean, default: false, description: "weight each pair's loss by 1/(1 + sigma^2/s0) from MC-dropout passes (uncertainty.weighting)"}
        heteroscedastic: {type: boolean, default: false, description: "opt-in: the regressor also predicts a log-variance per DoF (aleatoric sigma^2), trained with a Gaussian NLL of weight uncertainty.heteroscedastic.nll_weight; the paper's variants leave it off"}

  ablation:
    type: object
    additionalProperties: false
    default: {}
    description: "reports/tables/ablation_effects: each variant with a parent against it, paired per test scan (ultrasodm.metrics.effects)"
    properties:
      metrics:
        type: array
        items: {type: string}
        minItems: 1
        default: [DE, FD, FDR, HD, GPE_score]
        description: per-scan metrics whose effects are estimated (columns of the per-scan test tables)
      contrasts:
        type: array
        items: {type: array, items: {type: string}, minItems: 2, maxItems: 2}
        default: []
        description: "more [variant, reference] pairs, e.g. the full model against the baseline (the paper's relative improvements)"
      drift_variants:
        type: array
        items: {type: string}
        default: []
        description: "rows whose drift along the test scans reports/figures/drift_curves draws (the long-context row and its parent)"
      paper:
        type: [object, "null"]
        additionalProperties: false
        default: null
        description: "the paper's relative improvements of one pair (its Table 2: UltrasODM (+HITL) against the baseline), shown beside this run's in reports/tables/ablation_summary.md"
        properties:
          variant: {type: string, description: the paper's improved row here}
          reference: {type: string, description: the row it improves on}
          relative: {type: object, additionalProperties: {type: number}, description: "metric -> the paper's relative change in % (DR is FDR here)"}
      bootstrap: {type: integer, minimum: 100, default: 10000, description: subject-cluster bootstrap resamples}
      confidence: {type: number, exclusiveMinimum: 0, exclusiveMaximum: 1, default: 0.95, description: level of the intervals}
      seed: {type: integer, minimum: 0, default: 0, description: seed of the bootstrap resamples}
      max_ci_width:
        type: object
        additionalProperties: {type: number, exclusiveMinimum: 0}
        default: {DE: 1.0, GPE_score: 0.06}
        description: "metric -> the widest CI of a buildup step that the test set is sized for (reports/tables/ablation_power.csv says met or missed)"

  evaluation:
    description: "metrics of every scan (ultrasodm.metrics; definitions in the project's metrics.md): DE, FD, FDR, ADR, MD, SD, HD (mm, rates in %), MEA (deg) and the TUS-REC GPE, LPE, GLE, LLE (mm) with their TUS-REC2025 normalised scores (X_score = 1 - X / X_identity, final_score their mean); undefined rates (denominator < 0.1 mm) are NaN"
    type: object
    additionalProperties: false
    default: {}
    properties:
      drift_points:
        type: string
        enum: [reference, centre]
        default: reference
        description: "points of FD, FDR, ADR, MD, SD, HD: the mean over centre, (1,1), (W,1), or the centre only"
      rate_denominator:
        type: string
        enum: [path, straight]
        default: path
        description: "denominator of FDR and ADR: ground-truth path length, or straight-line distance from frame 0"
      chunk_frames:
        description: "frames per chunk of dense displacement fields held at once by the TUS-REC metrics: peak memory grows ~35 MB per chunk frame at 480 x 640 (1600-frame scan: 245 MB at 2, 1.37 GB at 32)"
        type: integer
        minimum: 1
        default: 2

  uncertainty:
    description: "per-frame uncertainty (MC dropout: sigma^2 = mean squared spread of K stochastic predictions of the local transform, rad and mm unscaled as in the paper), the estimators compared, the gate's calibration and the targets (ultrasodm.uncertainty)"
    type: object
    additionalProperties: false
    default: {}
    properties:
      seeds:
        type: [array, "null"]
        items: {type: integer, minimum: 0}
        uniqueItems: true
        minItems: 1
        default: null
        description: "training seeds the HITL layer runs on (null: the top-level seeds); each a seed of every uncertainty variant"
      k: {type: integer, minimum: 2, default: 10, description: MC-dropout passes per frame (the paper's K)}
      seed: {type: integer, minimum: 0, default: 0, description: seed of the MC-dropout masks}
      passes_per_call:
        type: [integer, "null"]
        minimum: 1
        default: null
        description: MC passes batched into one forward call (null = all K at once)
      calibration:
        description: "how the gate's thresholds tau1 (caution) and tau2 (critical) are chosen on the validation split"
        type: object
        additionalProperties: false
        default: {}
        properties:
          rule:
            description: "how tau1, tau2 are chosen on validation; isotonic: where E[error | sigma^2] (isotonic regression) reaches the acceptable / critical error, else just above the largest validation sigma^2; quantile: sigma^2 quantiles (an alert budget); sensitivity: the largest tau that still flags target_sensitivity of the validation frames above each error level; false_alarm (config.yaml): the smallest tau flagging at most false_alarm_rates of the event-free validation frames, the prompt budget (all frames when the data carry no events)"
            type: string
            enum: [isotonic, quantile, sensitivity, false_alarm]
            default: isotonic
          sigma2_quantiles:
            type: array
            items: {type: number, exclusiveMinimum: 0, exclusiveMaximum: 1}
            minItems: 2
            maxItems: 2
            default: [0.8, 0.95]
            description: validation sigma2 quantiles giving tau1, tau2 under rule quantile
          false_alarm_rates:
            type: array
            items: {type: number, minimum: 0, exclusiveMaximum: 1}
            minItems: 2
            maxItems: 2
            default: [0.05, 0.01]
            description: "rule false_alarm: the shares of event-free validation frames at caution or above (tau1) and critical (tau2), at most"
          target_sensitivity: {type: number, exclusiveMinimum: 0, maximum: 1, default: 0.8, description: "rule sensitivity: share of the validation frames above the acceptable / critical error that tau1 / tau2 flag"}
          acceptable_error_mm: {type: [number, "null"], exclusiveMinimum: 0, default: null, description: "per-frame error a clinician accepts (mean corner distance of T_{t-1<-t}, mm); null: acceptable_error_quantile of the validation errors"}
          critical_error_mm: {type: [number, "null"], exclusiveMinimum: 0, default: null, description: "per-frame error counted as critical (mm); null: critical_error_quantile of the validation errors"}
          acceptable_error_quantile: {type: number, exclusiveMinimum: 0, exclusiveMaximum: 1, default: 0.8, description: "quantile of the validation per-frame errors used when acceptable_error_mm is null"}
          critical_error_quantile: {type: number, exclusiveMinimum: 0, exclusiveMaximum: 1, default: 0.95, description: "quantile of the validation per-frame errors used when critical_error_mm is null"}
          n_bins: {type: integer, minimum: 2, default: 10, description: "equal-count sigma^2 bins of the reliability plot"}
      intervals:
        description: "trajectory-level trust (ultrasodm.uncertainty.conformal): split-conformal intervals [0, q u] of each scan's FD and DE, u the scan's sum (FD) or mean cumulative sum (DE) of the gate estimator's per-frame error scales, q from the validation scans"
        type: object
        additionalProperties: false
        default: {}
        properties:
          alpha: {type: number, exclusiveMinimum: 0, exclusiveMaximum: 1, default: 0.1, description: "miscoverage: 0.1 gives 90 % intervals (needs >= 9 validation scans for a finite q)"}
          large_quantile: {type: number, exclusiveMinimum: 0, exclusiveMaximum: 1, default: 0.75, description: "the adaptivity check's large-error scans: those above this quantile of the test scans' FD (or DE)"}
      weighting:
        description: "the loss weights of variants with uncertainty_weighting: true (w = 1/(1 + sigma^2/s0), normalised to mean 1)"
        type: object
        additionalProperties: false
        default: {}
        properties:
          passes: {type: integer, minimum: 2, default: 4, description: MC passes per training batch for the weights}
          s0: {type: [number, "null"], exclusiveMinimum: 0, default: null, description: "sigma^2 scale in w = 1/(1 + sigma^2/s0), the weights then normalised to mean 1 (null: the batch median of sigma^2)"}
      heteroscedastic:
        description: "the heteroscedastic head of variants with heteroscedastic: true (opt-in: config/ablations/heteroscedastic.yaml)"
        type: object
        additionalProperties: false
        default: {}
        properties:
          nll_weight: {type: number, exclusiveMinimum: 0, default: 1.0, description: "weight of the Gaussian NLL term of variants with heteroscedastic: true (the mean is detached in it)"}
      estimators:
        type: object
        additionalProperties: false
        default: {}
        description: "the per-frame uncertainty estimators compared on the same frames (ultrasodm.uncertainty.estimators); the best on VALIDATION feeds the gate"
        properties:
          candidates:
            description: "estimators compared on the same frames by calibrate_uncertainty: mc_dropout (the paper), ensemble (variance of the seeds' predictions), heteroscedastic (the head's variance), combined (aleatoric + ensemble), error_model (the label-free learned error model: the predicted log local error from the network's outputs and the frame diagnostics, fitted on validation predictions), acquisition (P(acquisition failure) from the frame diagnostics, fitted on train's simulator events: scored beside the others and naming the prompts' causes, never the gate's estimator); those a variant cannot give are skipped (ensemble / combined need >= 2 seeds, heteroscedastic / combined a heteroscedastic variant, acquisition the synthetic data's events), so the default run compares mc_dropout, ensemble, error_model and acquisition"
            type: array
            items: {type: string, enum: [mc_dropout, ensemble, heteroscedastic, combined, error_model, acquisition]}
            uniqueItems: true
            minItems: 1
            default: [mc_dropout, ensemble, heteroscedastic, combined, error_model, acquisition]
          select:
            description: "validation criterion choosing, among the label-free candidates, the estimator whose score feeds the gate, reacquisition, the trajectory intervals and figures (mean over seeds, highest wins; ties: the order of candidates): auroc_worst, spearman, or auroc_flag (AUROC for the frames the gate should flag: the worst decile of the error or an injected acquisition event; equal to auroc_worst on data without events)"
            type: string
            enum: [auroc_worst, spearman, auroc_flag]
            default: auroc_worst
          acquisition:
            type: object
            additionalProperties: false
            default: {}
            description: "the acquisition-failure classifier (ultrasodm.uncertainty.acquisition): logistic regression on the frame diagnostics (each through a spline basis), fitted on the train split"
            properties:
              C: {type: number, exclusiveMinimum: 0, default: 1.0, description: "inverse L2 regularisation strength of the logistic regression"}
              seed: {type: integer, default: 0, description: "random_state of the fit"}
              spline_knots: {type: integer, minimum: 0, not: {const: 1}, default: 4, description: "knots of the cubic B-spline basis (uniform over the training range, constant beyond) each standardised diagnostic goes through, so the classifier is additive, not linear, in each; 0: linear; 4 raised the test AUROC for event frames from 0.77 to 0.84 (docs/experiments.md)"}
              hold_probability: {type: number, exclusiveMinimum: 0, exclusiveMaximum: 1, default: 0.5, description: "the cascade's held baseline leaves out the frames its first stage gives P(event) >= this (ultrasodm.uncertainty.acquisition.AcquisitionCascade); 0.5 chosen by subject-grouped cross-validation on train (docs/experiments.md, acquisition gate)"}
              hold_folds: {type: integer, minimum: 2, default: 6, description: "subject folds of the first stage's out-of-fold scores, on which the second stage learns the held baseline with its mistakes"}
          error_model:
            type: object
            additionalProperties: false
            default: {}
            description: "the label-free error model (ultrasodm.uncertainty.error_model): scikit-learn HistGradientBoostingRegressor of log(local error) on the MC-dropout sigma^2, the predicted motion, the frame index and the frame diagnostics, fitted on the validation predictions of every seed; validation frames scored out-of-fold over subject folds"
            properties:
              folds: {type: integer, minimum: 2, default: 6, description: "subject folds of the validation split's out-of-fold scores (fewer when there are fewer subjects)"}
              context_windows: {type: array, items: {type: integer, minimum: 1}, default: [5, 15, 45], description: "temporal context: each feature's causal mean over the last w frames for every w (and its mean since the scan's first pair) joins the frame's own features"}
              max_iter: {type: integer, minimum: 1, default: 100, description: "boosting iterations (trees)"}
              learning_rate: {type: number, exclusiveMinimum: 0, default: 0.05, description: "shrinkage of each tree"}
              max_leaf_nodes: {type: integer, minimum: 2, default: 7, description: "leaves per tree"}
              min_samples_leaf: {type: integer, minimum: 1, default: 40, description: "frames per leaf, at least"}
              l2_regularization: {type: number, minimum: 0, default: 0.0, description: "L2 penalty of the leaf values"}
              seed: {type: integer, default: 0, description: "random_state of the fit"}
          worst_quantile: {type: number, exclusiveMinimum: 0, exclusiveMaximum: 1, default: 0.9, description: "frames above this quantile of a split's per-frame errors are the positives of auroc_worst (0.9: the worst decile)"}
      targets:
        type: object
        additionalProperties: false
        default: {}
        description: "targets of reports/tables/uncertainty_targets.csv (met / missed, and by how much)"
        properties:
          auroc_worst: {type: number, default: 0.85, description: "test AUROC of the chosen estimator for the worst-decile frames, at least"}
          gate_sensitivity: {type: number, default: 0.8, description: "share of test frames with error above the acceptable level that the gate flags, at least"}
          gate_flagged_share: {type: number, default: 0.25, description: "share of all test frames the gate flags (caution or critical), at most"}
          selective_risk: {type: number, default: 0.6, description: "mean local error of the test frames the gate calls safe over that of all test frames, at most"}
          interval_coverage: {type: array, items: {type: number, minimum: 0, maximum: 1}, minItems: 2, maxItems: 2, default: [0.85, 0.95], description: "[low, high]: the share of test scans whose FD (DE) lies in its conformal interval (alpha 0.1) must lie in this range"}
          interval_adaptivity: {type: number, default: 0.5, description: "share of the large-error test scans (top quarter of FD / DE) whose interval is in the widest quarter, at least"}
          prompt_accuracy: {type: number, default: 0.8, description: "share of event frames given the expected gated prompt, at least"}
          false_prompt_rate: {type: number, default: 0.05, description: "share of event-free frames given a gated prompt, at most"}

  hitl:
    description: "the human-in-the-loop layer: prompts, saliency and closed-loop reacquisition (ultrasodm.hitl); prompts and reacquisition need the simulator's events and phantoms (synthetic data only)"
    type: object
    additionalProperties: false
    default: {}
    properties:
      prompts:
        description: "the operator prompt of each caution / critical frame, by the learned cause stage or the hand-set rules on the causal frame diagnostics (first match wins: contact, blur, slip, speed, elevational decorrelation, else Reacquire at same location); the rules' thresholds come from a grid search on train + val of the default data (docs/experiments.md, prompts)"
        type: object
        additionalProperties: false
        default: {}
        properties:
          generator: {type: string, enum: [learned, rules], default: learned, description: "learned: the prompt of the most probable cause (rapid motion, poor contact, a slip left or right) by the acquisition estimator's cause stage, fitted on the train split's event frames without class weights (needs the acquisition estimator); rules: the diagnostic rules below; learned won the subject-grouped cross-validation (docs/experiments.md, prompts)"}
          gate: {type: string, enum: [acquisition, gate], default: acquisition, description: "which frames get a prompt: acquisition (the acquisition cascade's failure probability, thresholds at most false_alarm_rates of the event-free validation frames: a prompt says what went wrong in the acquisition; needs the cascade among the candidates and the synthetic data, else the gate's levels), gate (the error gate's caution / critical frames, the paper's loop)"}
          false_alarm_rates:
            type: array
            items: {type: number, minimum: 0, exclusiveMaximum: 1}
            minItems: 2
            maxItems: 2
            default: [0.05, 0.01]
            description: "gate acquisition: the shares of event-free validation frames prompted at caution or above and at critical, at most (the prompt budget)"
          history: {type: integer, minimum: 1, default: 30, description: "frames in the causal running baseline (median) of the frame diagnostics; 30 kept: 45-60 gained inside the folds' spread and 120 lost (docs/experiments.md, prompts)"}
          contact_asymmetry: {type: number, exclusiveMinimum: 0, default: 0.2, description: "rule 'Increase contact pressure': |log change of the left half's brightness - log change of the right half's| against the baseline at or above which one side lost contact"}
          contact_brightness_ratio: {type: number, exclusiveMinimum: 0, default: 0.95, description: "rule 'Increase contact pressure': ... provided the frame is at most this bright relative to its baseline"}
          blur_sharpness_ratio: {type: number, exclusiveMinimum: 0, default: 0.5, description: "rule 'Slow down probe': sharpness (Laplacian variance / brightness^2) relative to the baseline at or below which a frame is blurred"}
          slip_dx_mm: {type: number, exclusiveMinimum: 0, default: 1.2, description: "rule 'Rescan left/right boundary': sudden change of the mean horizontal image motion (mm per frame, from the flow) that means a lateral slip"}
          fast_speed_ratio: {type: number, exclusiveMinimum: 1, default: 2.0, description: "rule 'Slow down probe': flow speed relative to the baseline at or above which the probe moves too fast"}
          fast_elevational_decorrelation: {type: number, exclusiveMinimum: 0, maximum: 1.5, default: 0.3, description: "rule 'Slow down probe' for gated frames no other rule explains: motion-compensated sqrt(1 - NCC) at or above which the probe sweeps too fast across the image plane (the in-plane flow speed does not see it); 0.3 chosen on validation (docs/experiments.md, prompts)"}
      saliency:
        description: "saliency maps of flagged frames (ultrasodm.hitl.saliency, reports/figures/saliency_examples)"
        type: object
        additionalProperties: false
        default: {}
        properties:
          n_examples: {type: integer, minimum: 1, default: 4, description: "caution / critical test frames shown (one per injected event kind first; the most uncertain frames when the gate flagged none)"}
          ig_steps: {type: integer, minimum: 1, default: 16, description: "integrated-gradients steps of the pose saliency"}
      reacquisition:
        description: "closed-loop reacquisition: the simulator re-renders the critical frames and the drift is scored again (synthetic data only)"
        type: object
        additionalProperties: false
        default: {}
        properties:
          random_control: {type: boolean, default: true, description: "also re-render as many randomly chosen frames as the gate flagged: the control the reacquisition cut is measured against"}
          max_scans: {type: [integer, "null"], minimum: 1, default: null, description: "test scans re-rendered, evenly spread over the sorted keys (null: all); each costs a few seconds of re-rendering and MC passes per condition"}

  apply:
    description: "apply each variant's best seed (highest validation mean of select_metric for names ending in score, else lowest; ties: the first seed) to the raw scans of the held-out split through `ultrasodm predict`'s code, export the TUS-REC DDFs (GP, GL, LP, LL) and score them from the arrays (rules apply_best_model, tabulate_apply_scores; results/apply/, reports/tables/tusrec_{split}_scores.csv)"
    type: object
    additionalProperties: false
    default: {}
    properties:
      split: {type: string, enum: [train, val, test], default: test, description: split whose raw scans are predicted}
      variants:
        type: [array, "null"]
        items: {type: string}
        default: null
        description: "the variants applied (null: every variant); the default applies the baseline and the full model, since the tables score every row from the same predictions already"
      select_metric: {type: string, default: final_score, description: "validation metric that picks the seed (names ending in 'score': highest wins; others: lowest)"}
      uncertainty: {type: boolean, default: true, description: "MC-dropout sigma^2 (uncertainty.k passes, uncertainty.seed) and gate levels for the variants whose stages name uncertainty: the chosen estimator's levels (thresholds.json) when one model gives its score here (MC dropout, the acquisition classifier), else MC dropout's (thresholds_mc_dropout.json)"}
      compression: {type: string, enum: [none, lzf, gzip], default: lzf, description: HDF5 filter of the exported pixel DDFs GP and LP of a kept export (keep_exports; a deleted one is written unfiltered)}
      keep_exports: {type: boolean, default: false, description: "keep the DDF export folders (large: 2 x (N-1) x 3 x H x W float32 per scan); false deletes them once scored"}

  performance:
    description: "the benchmarks (rules/performance.smk): the temporal module's sequence scaling, streaming inference, each estimator's streaming cost, the TUS-REC metrics' time and memory"
    type: object
    additionalProperties: false
    properties:
      scaling_lengths:
        description: "sequence lengths (frames) at which the Mamba temporal module and a transformer of the same width are timed"
        type: array
        items: {type: integer, minimum: 2}
        minItems: 2
        default: [64, 128, 256, 512, 1024, 2048, 4096]
      scaling_repeats: {type: integer, minimum: 1, default: 3, description: "timed repeats per length (the median is reported)"}
      streaming_max_frames: {type: integer, minimum: 8, default: 200, description: "frames of one test scan streamed frame by frame in the streaming benchmark"}
      estimator_max_frames: {type: integer, minimum: 8, default: 60, description: "frames of the first test scan timed by benchmark_estimators (streaming cost of each uncertainty estimator)"}
      streaming_engine:
        description: "what runs the streamed network's per-pair and per-window parts (ultrasodm.predict.engines): torch (eager), torchscript (trace + freeze) or onnxruntime (the fastest on CPU: docs/streaming_options.md); the same outputs either way (the dropout draws stay in torch)"
        enum: [torch, torchscript, onnxruntime]
        default: onnxruntime
      streaming_compare_engines:
        type: array
        items: {enum: [torch, torchscript, onnxruntime]}
        default: [torch]
        description: engines streamed beside it in the same run, for the speed-up
      metrics_scan_frames: {type: integer, minimum: 2, default: 1600, description: "length of the synthetic scan the TUS-REC metrics benchmark scores (time and peak memory; the real scans' length)"}
      metrics_image_size:
        description: "frame size (H, W) of that scan (the real 480 x 640)"
        type: array
        items: {type: integer, minimum: 1}
        minItems: 2
        maxItems: 2
        default: [480, 640]

  report:
    description: "tables and figures under reports/ (ultrasodm.reporting), each in `snakemake --report reports/report.html` with its caption; tables give per variant the mean over seeds of each seed's mean over the test scans, with the SD over seeds, rows in the paper's order (earlier methods, the build-up, the ablations) and further variants last; Table 1's DR is FDR / 100; reports/summary.md puts the run's tables on one page"
    type: object
    additionalProperties: false
    default: {}
    properties:
      ablation_metrics:
        type: array
        items: {type: string, enum: [DR, DE, FD, FDR, ADR, MD, SD, HD, MEA, GPE, LPE, GLE, LLE, GPE_score, LPE_score, GLE_score, LLE_score, final_score]}
        minItems: 1
        uniqueItems: true
        default: [DE, FD, HD]
        description: metrics drawn in reports/figures/ablation (one panel each)
      trajectory:
        description: "the 3-D trajectory comparison (reports/figures/trajectories)"
        type: object
        additionalProperties: false
        default: {}
        properties:
          variants:
            type: array
            items: {type: string}
            minItems: 1
            default: [baseline, flow, ultrasodm]
            description: methods side by side (configured variants only; others are left out)
          n_scans: {type: integer, minimum: 1, default: 3, description: test scans drawn (evenly spread over the sorted keys)}
          scans:
            type: [array, "null"]
            items: {type: string}
            default: null
            description: explicit test scan keys (sub%03d__name) instead of n_scans
          seed: {type: [integer, "null"], minimum: 0, default: null, description: training seed drawn (null = the first of seeds)}
          equal_axes: {type: boolean, default: false, description: "true: equal mm per unit on x, y, z (false magnifies lateral drift)"}
      safety_loop:
        description: "the safety-loop figure on one test scan (reports/figures/safety_loop: uncertainty, gate, saliency, prompt)"
        type: object
        additionalProperties: false
        default: {}
        properties:
          scan: {type: ["string", "null"], default: null, description: "test scan drawn (null = the one with the most distinct gate levels, then flagged frames)"}
          n_examples: {type: integer, minimum: 1, maximum: 6, default: 3, description: "example frames explained (the most uncertain critical, a caution, the least uncertain safe frame, then the most uncertain others)"}
