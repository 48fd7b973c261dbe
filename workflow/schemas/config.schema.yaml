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

  contrastive:
    type: object
    additionalProperties: false
    properties: {}

  grouping:
    type: object
    additionalProperties: false
    properties: {}

  tracking:
    type: object
    additionalProperties: false
    properties:
      uri: {type: string, default: "sqlite:///results/mlflow/mlflow.db"}
      artifact_root: {type: string, default: results/mlflow/artifacts}
      experiment: {type: string, default: ultrasodm-synthetic}

  seeds:
    type: array
    items: {type: integer, minimum: 0}
    minItems: 1
    default: [0, 1, 2]

  training:
    type: object
    additionalProperties: false
    properties: {}

  variants:
    type: object
    description: variant name -> variant settings (see ultrasodm.models.registry)
    additionalProperties: {type: object}

  evaluation:
    type: object
    additionalProperties: false
    properties: {}

  uncertainty:
    type: object
    additionalProperties: false
    properties: {}

  hitl:
    type: object
    additionalProperties: false
    properties: {}

  report:
    type: object
    additionalProperties: false
    properties: {}
