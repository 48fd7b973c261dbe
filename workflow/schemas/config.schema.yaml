$schema: "https://json-schema.org/draft/2020-12/schema"
description: >
  Configuration of the UltrasODM reproduction. Defaults live here; a key that is not declared
  stops the run before any job starts (additionalProperties: false on every section).
type: object
additionalProperties: false
properties:
  seed: {type: integer, minimum: 0, default: 0, description: master seed}
  device: {type: string, enum: [cpu, cuda, auto], default: cpu}

  data:
    type: object
    additionalProperties: false
    properties:
      source: {type: string, enum: [synthetic, tusrec], default: synthetic}
      root: {type: string, default: results/data/synthetic}
      name: {type: string, default: synthetic-tusrec}
      skip_bad_scans: {type: boolean, default: false}
      min_frames:
        type: integer
        minimum: 2
        default: 16
        description: scans with fewer frames are invalid (must cover the longest training/inference window)
      rotation_tol:
        type: number
        exclusiveMinimum: 0
        default: 0.01
        description: largest |R^T R - I| accepted for a tracker pose's rotation
    required: [source, root]

  simulate:
    type: object
    additionalProperties: false
    properties:
      seed: {type: integer, minimum: 0, default: 2024}
      n_subjects: {type: integer, minimum: 2, default: 10}
      scans_per_subject: {type: integer, minimum: 1, maximum: 24, default: 4}
      n_frames: {type: integer, minimum: 16, default: 120}
      image_size:
        type: array
        items: {type: integer, minimum: 16}
        minItems: 2
        maxItems: 2
        default: [120, 160]
      landmarks_per_scan: {type: integer, minimum: 0, default: 20}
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
        type: array
        items: {type: number, minimum: 0, maximum: 30}
        minItems: 2
        maxItems: 2
        default: [8.0, 12.0]
        description: range of the per-sweep habitual tilt towards the elbow, the same whatever the direction of travel (deg); [0, 0] = upright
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
        type: string
        enum: [paired, half_fraction]
        default: paired
        description: how protocols are dealt to subjects; paired = one arm per subject, both planes in both directions; half_fraction = the earlier design (within a subject the arm decides each plane's direction)
      path_length_mm:
        type: number
        minimum: 0
        default: 250.0
        description: nominal length of a real sweep (mm) over which C and S paths are laid out; a sweep runs along a random stretch of it; 0 = the path is fitted to the sweep itself (the earlier simulator)
      reversals_per_100_frames: {type: number, minimum: 0, default: 1.0}
      events:
        type: object
        additionalProperties: false
        description: expected number of each injected event per 100 frames
        default: {rapid_motion: 0.5, poor_contact: 0.5, gain: 0.5, slip: 0.5}
        properties:
          rapid_motion: {type: number, minimum: 0, default: 0.5}
          poor_contact: {type: number, minimum: 0, default: 0.5}
          gain: {type: number, minimum: 0, default: 0.5}
          slip: {type: number, minimum: 0, default: 0.5}
      tracker_noise_mm: {type: number, minimum: 0, default: 0.1}
      psf_fwhm_mm:
        type: array
        items: {type: number, exclusiveMinimum: 0}
        minItems: 3
        maxItems: 3
        default: [0.4, 0.8, 1.5]
        description: point-spread function FWHM (axial, lateral, elevational) in mm
      dynamic_range_db: {type: number, minimum: 20, maximum: 100, default: 55}

  split:
    type: object
    additionalProperties: false
    properties:
      n_folds: {type: integer, minimum: 3, default: 5}
      seed: {type: integer, minimum: 0, default: 4}
      train_folds: {type: array, items: {type: integer, minimum: 0}, default: [0, 1, 2]}
      val_folds: {type: array, items: {type: integer, minimum: 0}, default: [3]}
      test_folds: {type: array, items: {type: integer, minimum: 0}, default: [4]}

  preprocess:
    type: object
    additionalProperties: false
    properties:
      image_size:
        type: array
        items: {type: integer, minimum: 16}
        minItems: 2
        maxItems: 2
        default: [64, 80]

  flow:
    type: object
    additionalProperties: false
    properties:
      method: {type: string, enum: [dis, farneback], default: dis}
      dis_preset: {type: string, enum: [ultrafast, fast, medium], default: medium}
      dis_finest_scale:
        type: [integer, "null"]
        minimum: 0
        default: 0
        description: DIS pyramid level to stop at (0 = full resolution; null = the preset's own, 1)

  learnability:
    type: object
    additionalProperties: false
    default: {}
    description: the learnability stage (rule assess_learnability; ultrasodm.learnability)
    properties:
      fit_split: {type: string, enum: [train, val, test], default: train, description: split the linear probe is fit on}
      eval_split: {type: string, enum: [train, val, test], default: val, description: split the ceilings, probe and criterion are measured on}
      compare_split:
        type: [string, "null"]
        enum: [train, val, test, null]
        default: test
        description: a second split the ceilings (probe included) are also reported on, to read the networks' results against; null = none
      context: {type: integer, minimum: 0, default: 2, description: pairs on each side averaged into the probe's window features}
      direction_context: {type: [integer, "null"], minimum: 0, default: 15, description: "pairs on each side over which the criterion probe also averages its signed cues (the direction of a Per sweep needs ~1.5 s); null: context only"}
      per_plane: {type: boolean, default: true, description: one criterion probe per scanning plane (Par / Per); probe_window stays pooled}
      ridge_alpha: {type: number, exclusiveMinimum: 0, default: 0.01, description: ridge penalty per sample on standardised features}
      smooth_frames: {type: integer, minimum: 1, default: 9, description: moving-average width of the smoothed ground-truth ceiling}
      pass_ratio: {type: number, exclusiveMinimum: 0, default: 0.5, description: criterion, probe FD <= pass_ratio x no-motion FD per plane}
      decorrelation:
        type: object
        additionalProperties: false
        default: {}
        properties:
          max_lag: {type: integer, minimum: 1, default: 8, description: frame lags of the decorrelation pairs}
          bin_mm: {type: number, exclusiveMinimum: 0, default: 0.25}
          max_mm: {type: number, exclusiveMinimum: 0, default: 3.0}

  contrastive:
    type: object
    additionalProperties: false
    properties:
      embedding_dim: {type: integer, minimum: 2, default: 32}
      width: {type: integer, minimum: 4, multipleOf: 4, default: 16, description: channels of the encoder's first conv block}
      delta: {type: integer, minimum: 1, default: 2, description: "positives: 1 <= |a-p| <= delta frames"}
      delta_neg: {type: integer, minimum: 2, default: 4, description: "negatives: |a-n| >= Delta frames (> delta)"}
      margin: {type: number, exclusiveMinimum: 0, default: 0.2, description: triplet margin alpha}
      steps: {type: integer, minimum: 1, default: 400}
      batch_size: {type: integer, minimum: 1, default: 32, description: triplets per step}
      lr: {type: number, exclusiveMinimum: 0, default: 0.001}
      weight_decay: {type: number, minimum: 0, default: 1.0e-5}
      seed: {type: integer, minimum: 0, default: 0}
      eval_every: {type: integer, minimum: 0, default: 50, description: held-out triplet loss every n steps (0 = at the end only)}
      eval_triplets: {type: integer, minimum: 1, default: 512}

  grouping:
    type: object
    additionalProperties: false
    properties:
      eps: {type: number, exclusiveMinimum: 0, default: 0.5, description: DBSCAN eps = tau_sim (Euclidean, unit embeddings)}
      min_samples: {type: integer, minimum: 1, default: 2}
      phase_smooth: {type: integer, minimum: 1, default: 5, description: moving-average window (frames) of the sweep speed}
      phase_speed_frac: {type: number, minimum: 0, default: 0.3, description: "transition: |speed| <= this x median |speed|"}
      figure_scan: {type: ["string", "null"], default: null, description: test scan drawn in embeddings.png (null = the most mixed phases)}

  tracking:
    type: object
    additionalProperties: false
    properties:
      uri: {type: string, default: "sqlite:///results/mlflow/mlflow.db"}
      artifact_root: {type: string, default: results/mlflow/artifacts}
      experiment: {type: string, default: ultrasodm-synthetic}
      log_models: {type: boolean, default: true, description: "copy each model.pt into its MLflow run (artifact model/); false where disk is short"}
      view_metrics:
        type: array
        items: {type: string, pattern: "^(val|test)_"}
        minItems: 1
        default: [test_DE, test_FD, test_HD, test_final_score, val_final_score]
        description: "metric columns of the stored comparison view (viewStateShareKey=ablation), sorted by the first"

  seeds:
    type: array
    items: {type: integer, minimum: 0}
    minItems: 1
    default: [0, 1, 2]

  training:
    type: object
    additionalProperties: false
    default: {}
    description: training and inference settings shared by every variant (ultrasodm.training)
    properties:
      epochs: {type: integer, minimum: 1, default: 5, description: epochs (a checkpoint after each)}
      steps_per_epoch: {type: integer, minimum: 1, default: 50, description: optimiser steps per epoch (fixed counts, never wall-clock)}
      batch_size: {type: integer, minimum: 2, default: 8, description: windows per step (without batch_frames)}
      batch_frames:
        type: [integer, "null"]
        minimum: 4
        default: null
        description: "dynamic batching: frames per step; an epoch of window length T takes max(2, batch_frames // T) windows per step (null: batch_size at every length)"
      curriculum:
        type: object
        additionalProperties: false
        default: {}
        description: window length in frames grows linearly from start (first epoch) to end (last epoch)
        properties:
          start: {type: integer, minimum: 2, default: 3}
          end: {type: integer, minimum: 2, default: 7}
      window_stride: {type: integer, minimum: 1, default: 1, description: frames between the starts of training windows}
      lr: {type: number, exclusiveMinimum: 0, default: 5.0e-4, description: AdamW peak learning rate}
      weight_decay: {type: number, minimum: 0, default: 1.0e-5}
      schedule: {type: string, enum: [cosine, plateau, constant], default: cosine, description: "cosine: warm-up then cosine decay per step; plateau: x factor when the validation loss stalls for patience epochs"}
      warmup_steps: {type: integer, minimum: 0, default: 10}
      min_lr_ratio: {type: number, minimum: 0, maximum: 1, default: 0.05, description: final lr / peak lr of the cosine schedule}
      plateau_factor: {type: number, exclusiveMinimum: 0, exclusiveMaximum: 1, default: 0.5}
      plateau_patience: {type: integer, minimum: 0, default: 10}
      grad_clip: {type: number, exclusiveMinimum: 0, default: 1.0, description: max global gradient norm}
      mixed_precision: {type: boolean, default: true, description: bfloat16 autocast (CUDA only; CPU runs float32)}
      gradient_checkpointing: {type: boolean, default: true, description: recompute the encoder in backward (CUDA only)}
      num_workers: {type: integer, minimum: 0, default: 0, description: DataLoader worker processes}
      in_memory: {type: boolean, default: true, description: "load each split into memory (false: read windows from the HDF5 files)"}
      val_windows: {type: integer, minimum: 1, default: 16, description: fixed validation windows (longest length) scored after each epoch}
      loss:
        type: object
        additionalProperties: false
        default: {}
        description: weights of L_total = point L_point + velocity L_velocity + corr L_corr + mse L_MSE + ranking L_rank (ultrasodm.training.losses)
        properties:
          point: {type: number, minimum: 0, default: 1.0}
          velocity: {type: number, minimum: 0, default: 1.0}
          corr: {type: number, minimum: 0, default: 1.0}
          mse: {type: number, minimum: 0, default: 1.0}
          ranking: {type: number, minimum: 0, default: 0.0, description: DC2-Net margin ranking term (features of the pairs)}
          ranking_margin: {type: number, minimum: 0, default: 0.2}
          endpoint: {type: number, minimum: 0, default: 0.0, description: "point error of the window's chained last frame (mm^2)"}
          std: {type: number, minimum: 0, default: 0.0, description: squared parameter errors over the training-set SD (unitless)}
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
          token_dropout: {type: number, minimum: 0, maximum: 0.9, default: 0.0, description: "dropout on the tokens entering the temporal module (MC-dropout samples it too; 0: dropout in the regressor only)"}
          flow_context: {type: integer, minimum: 0, default: 31, description: "flow variants: each pair's flow also carries the mean flow of the last flow_context pairs (causal, read from before the window; 2 more flow channels, standardised at the flow encoder's input), the ~1.5 s a Per sweep's direction needs (docs/simulator.md); 0: the pair's flow only (the paper)"}
          efficientnet:
            type: object
            additionalProperties: false
            default: {}
            description: "torchvision EfficientNet; width 1.0 / depth 1.1 = B1 (1.0 / 1.0 = B0)"
            properties:
              width_mult: {type: number, exclusiveMinimum: 0, default: 0.25}
              depth_mult: {type: number, exclusiveMinimum: 0, default: 0.25}
              out_stride: {type: integer, enum: [8, 16, 32], default: 16}
              stochastic_depth: {type: number, minimum: 0, maximum: 1, default: 0.0}
          resnet:
            type: object
            additionalProperties: false
            default: {}
            description: ResNet-18 layout; base_width 64 = torchvision resnet18
            properties:
              base_width: {type: integer, minimum: 1, default: 16}
              out_stride: {type: integer, enum: [8, 16, 32], default: 16}
          cnn:
            type: object
            additionalProperties: false
            default: {}
            properties:
              widths: {type: array, items: {type: integer, minimum: 1}, minItems: 1, default: [16, 32, 64, 64]}
          flow_encoder:
            type: object
            additionalProperties: false
            default: {}
            properties:
              widths: {type: array, items: {type: integer, minimum: 1}, minItems: 1, default: [8, 16, 32]}
          mamba:
            type: object
            additionalProperties: false
            default: {}
            properties:
              n_layers: {type: integer, minimum: 1, default: 1}
              d_state: {type: integer, minimum: 1, default: 8}
              expand: {type: integer, minimum: 1, default: 2}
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
          window: {type: [integer, "null"], minimum: 2, default: null, description: "frames per window (null: curriculum.end)"}
          stride: {type: integer, minimum: 1, default: 1, description: frames between window starts (overlaps are averaged)}
          batch_size: {type: integer, minimum: 1, default: 16}

  variants:
    type: object
    description: variant name -> variant settings (ultrasodm.models.variants); every variant is trained and evaluated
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
        model: {type: string, enum: [network, constant_motion], default: network, description: "constant_motion: the training-set mean local transform, no network"}
        components:
          type: object
          additionalProperties: false
          default: {}
          properties:
            encoder: {type: string, enum: [efficientnet, resnet, cnn], default: efficientnet}
            flow: {type: string, enum: [none, input, blend], default: none, description: "input: flow as 2 extra encoder channels; blend: flow encoder + attention blend"}
            tokens: {type: string, enum: [pool, patch], default: pool, description: "pool: one token per pair; patch: video patch embedding + 3-D PE"}
            priors: {type: boolean, default: false, description: contrastive embeddings + DBSCAN group changes added to the tokens}
            temporal: {type: string, enum: [none, attention, inner_mamba, bi_mamba], default: none}
            streams:
              type: array
              items: {type: string, enum: [fps, nps]}
              uniqueItems: true
              default: []
              description: dual-stream sampling + Dual Mamba (+ gate with both) + cross-attention; needs tokens patch
        loss:
          type: object
          additionalProperties: false
          description: overrides of training.loss (same keys, no defaults here)
          properties:
            point: {type: number, minimum: 0}
            velocity: {type: number, minimum: 0}
            corr: {type: number, minimum: 0}
            mse: {type: number, minimum: 0}
            ranking: {type: number, minimum: 0}
            ranking_margin: {type: number, minimum: 0}
            endpoint: {type: number, minimum: 0}
            std: {type: number, minimum: 0}
        architecture:
          type: object
          description: overrides of training.architecture (same keys, nested; unknown keys stop the run when the DAG is built)
        lr: {type: [number, "null"], exclusiveMinimum: 0, default: null, description: "this variant's AdamW peak learning rate instead of training.lr (null: the shared rate); the schedule is the shared one"}
        uncertainty_weighting: {type: boolean, default: false, description: "weight each pair's loss by 1/(1 + sigma^2/s0) from MC-dropout passes (uncertainty.weighting)"}
        heteroscedastic: {type: boolean, default: false, description: "opt-in: the regressor also predicts a log-variance per DoF (aleatoric sigma^2), trained with a Gaussian NLL of weight uncertainty.heteroscedastic.nll_weight; the paper's variants leave it off"}

  evaluation:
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
        type: integer
        minimum: 1
        default: 2
        description: frames per DDF chunk of the TUS-REC metrics (peak memory grows with it)

  uncertainty:
    type: object
    additionalProperties: false
    default: {}
    properties:
      k: {type: integer, minimum: 2, default: 10, description: MC-dropout passes per frame (the paper's K)}
      seed: {type: integer, minimum: 0, default: 0, description: seed of the MC-dropout masks}
      passes_per_call:
        type: [integer, "null"]
        minimum: 1
        default: null
        description: MC passes batched into one forward call (null = all K at once)
      calibration:
        type: object
        additionalProperties: false
        default: {}
        properties:
          rule:
            type: string
            enum: [isotonic, quantile, sensitivity, false_alarm]
            default: isotonic
            description: "isotonic: tau where E[error|sigma2] reaches the error levels; quantile: sigma2 quantiles (alert budget); sensitivity: the largest tau that still flags target_sensitivity of the validation frames above each error level; false_alarm: the smallest tau flagging at most false_alarm_rates of the event-free validation frames (all frames when the data carry no events)"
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
          acceptable_error_mm: {type: [number, "null"], exclusiveMinimum: 0, default: null}
          critical_error_mm: {type: [number, "null"], exclusiveMinimum: 0, default: null}
          acceptable_error_quantile: {type: number, exclusiveMinimum: 0, exclusiveMaximum: 1, default: 0.8}
          critical_error_quantile: {type: number, exclusiveMinimum: 0, exclusiveMaximum: 1, default: 0.95}
          n_bins: {type: integer, minimum: 2, default: 10}
      weighting:
        type: object
        additionalProperties: false
        default: {}
        properties:
          passes: {type: integer, minimum: 2, default: 4, description: MC passes per training batch for the weights}
          s0: {type: [number, "null"], exclusiveMinimum: 0, default: null, description: "sigma^2 scale; null = batch median"}
      heteroscedastic:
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
            type: array
            items: {type: string, enum: [mc_dropout, ensemble, heteroscedastic, combined, acquisition]}
            uniqueItems: true
            minItems: 1
            default: [mc_dropout, ensemble, heteroscedastic, combined, acquisition]
            description: "estimators considered (those a variant cannot give are skipped: ensemble and combined need >= 2 seeds, heteroscedastic and combined a heteroscedastic variant, acquisition the synthetic data's events)"
          select:
            type: string
            enum: [auroc_worst, spearman, auroc_flag]
            default: auroc_worst
            description: "validation criterion choosing the gate's estimator (mean over seeds, highest wins; ties: the order of candidates); auroc_flag: AUROC for the worst-decile frames or those with an acquisition event"
          acquisition:
            type: object
            additionalProperties: false
            default: {}
            description: "the acquisition-failure classifier (ultrasodm.uncertainty.acquisition): logistic regression on the frame diagnostics (each through a spline basis), fitted on the train split"
            properties:
              C: {type: number, exclusiveMinimum: 0, default: 1.0, description: "inverse L2 regularisation strength of the logistic regression"}
              seed: {type: integer, default: 0, description: "random_state of the fit"}
              spline_knots: {type: integer, minimum: 0, not: {const: 1}, default: 4, description: "knots of the cubic B-spline basis each standardised diagnostic goes through (0: linear in the diagnostics; >= 2 otherwise)"}
              hold_probability: {type: number, exclusiveMinimum: 0, exclusiveMaximum: 1, default: 0.5, description: "the cascade's held baseline leaves out the frames its first stage gives P(event) >= this (ultrasodm.uncertainty.acquisition.AcquisitionCascade)"}
              hold_folds: {type: integer, minimum: 2, default: 6, description: "subject folds of the first stage's out-of-fold scores, on which the second stage learns the held baseline with its mistakes"}
          worst_quantile: {type: number, exclusiveMinimum: 0, exclusiveMaximum: 1, default: 0.9, description: "frames above this quantile of a split's per-frame errors are the positives of auroc_worst (0.9: the worst decile)"}
      targets:
        type: object
        additionalProperties: false
        default: {}
        description: "targets of reports/tables/uncertainty_targets.csv (met / missed, and by how much)"
        properties:
          auroc_worst: {type: number, default: 0.8, description: "test AUROC of the chosen estimator for the worst-decile frames, at least"}
          gate_sensitivity: {type: number, default: 0.8, description: "share of test frames with error above the acceptable level that the gate flags, at least"}
          prompt_accuracy: {type: number, default: 0.8, description: "share of event frames given the expected gated prompt, at least"}
          false_prompt_rate: {type: number, default: 0.05, description: "share of event-free frames given a gated prompt, at most"}
          reacquisition_cut: {type: number, default: 0.25, description: "1 - FD(reacquired) / FD(random control of as many frames), mean over the affected scans, at least"}

  hitl:
    type: object
    additionalProperties: false
    default: {}
    properties:
      prompts:
        type: object
        additionalProperties: false
        default: {}
        properties:
          generator: {type: string, enum: [learned, rules], default: learned, description: "learned: the prompt of the most probable cause by the acquisition estimator's cause stage (needs the acquisition estimator); rules: the diagnostic rules"}
          history: {type: integer, minimum: 1, default: 30}
          contact_asymmetry: {type: number, exclusiveMinimum: 0, default: 0.2}
          contact_brightness_ratio: {type: number, exclusiveMinimum: 0, default: 0.95}
          blur_sharpness_ratio: {type: number, exclusiveMinimum: 0, default: 0.5}
          slip_dx_mm: {type: number, exclusiveMinimum: 0, default: 1.2}
          fast_speed_ratio: {type: number, exclusiveMinimum: 1, default: 2.0}
          fast_elevational_decorrelation: {type: number, exclusiveMinimum: 0, maximum: 1.5, default: 0.3, description: "gated frames without another cause: motion-compensated sqrt(1 - NCC) at or above which the probe sweeps too fast across the image plane"}
      saliency:
        type: object
        additionalProperties: false
        default: {}
        properties:
          n_examples: {type: integer, minimum: 1, default: 4}
          ig_steps: {type: integer, minimum: 1, default: 16}
      reacquisition:
        type: object
        additionalProperties: false
        default: {}
        properties:
          random_control: {type: boolean, default: true}

  apply:
    type: object
    additionalProperties: false
    default: {}
    description: apply the best checkpoint of each variant to the held-out split, export TUS-REC DDFs, score them (ultrasodm.submission.apply)
    properties:
      split: {type: string, enum: [train, val, test], default: test, description: split whose raw scans are predicted}
      select_metric: {type: string, default: final_score, description: "validation metric that picks the seed (names ending in 'score': highest wins; others: lowest)"}
      uncertainty: {type: boolean, default: true, description: MC-dropout sigma^2 and gate levels for the variants whose stages name uncertainty}
      compression: {type: string, enum: [none, lzf, gzip], default: lzf, description: HDF5 filter of the exported pixel DDFs GP and LP of a kept export (keep_exports; a deleted one is written unfiltered)}
      keep_exports: {type: boolean, default: false, description: "keep the DDF export folders (large: 2 x (N-1) x 3 x H x W float32 per scan); false deletes them once scored"}

  performance:
    type: object
    additionalProperties: false
    properties:
      scaling_lengths:
        type: array
        items: {type: integer, minimum: 2}
        minItems: 2
        default: [64, 128, 256, 512, 1024, 2048, 4096]
      scaling_repeats: {type: integer, minimum: 1, default: 3}
      streaming_max_frames: {type: integer, minimum: 8, default: 200}
      estimator_max_frames: {type: integer, minimum: 8, default: 60, description: "frames of the first test scan timed by benchmark_estimators (streaming cost of each uncertainty estimator)"}
      streaming_engine:
        enum: [torch, torchscript, onnxruntime]
        default: onnxruntime
        description: what runs the streamed network's per-pair and per-window parts (ultrasodm.predict.engines)
      streaming_compare_engines:
        type: array
        items: {enum: [torch, torchscript, onnxruntime]}
        default: [torch]
        description: engines streamed beside it in the same run, for the speed-up
      metrics_scan_frames: {type: integer, minimum: 2, default: 1600}
      metrics_image_size:
        type: array
        items: {type: integer, minimum: 1}
        minItems: 2
        maxItems: 2
        default: [480, 640]

  report:
    type: object
    additionalProperties: false
    default: {}
    description: tables and figures under reports/ (ultrasodm.reporting)
    properties:
      ablation_metrics:
        type: array
        items: {type: string, enum: [DR, DE, FD, FDR, ADR, MD, SD, HD, MEA, GPE, LPE, GLE, LLE, GPE_score, LPE_score, GLE_score, LLE_score, final_score]}
        minItems: 1
        uniqueItems: true
        default: [DE, FD, HD]
        description: metrics drawn in reports/figures/ablation (one panel each)
      trajectory:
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
        type: object
        additionalProperties: false
        default: {}
        properties:
          scan: {type: ["string", "null"], default: null, description: "test scan drawn (null = the one with the most distinct gate levels, then flagged frames)"}
          n_examples: {type: integer, minimum: 1, maximum: 6, default: 3, description: example frames explained (critical, caution, safe first)}
