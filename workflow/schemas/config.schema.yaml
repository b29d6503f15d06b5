$schema: https://json-schema.org/draft/2020-12/schema
title: ALTER pipeline configuration
description: >
  One file per scale under workflow/config/. Defaults are filled from this schema; unknown keys are
  rejected. Sections are defined in the schema fragments beside this file.
type: object
additionalProperties: false
required: [scale]
properties:
  scale:
    description: Which scale this file describes (selects workflow/config/SCALE.yaml).
    enum: [smoke, default, paper, paper-tiny]
  seed:
    description: Root seed of the pipeline; every stage derives its own seeds from it.
    type: integer
    minimum: 0
    default: 0
  threads:
    description: Threads per training or evaluation job.
    type: integer
    minimum: 1
    default: 2
  device:
    description: >
      Where the training jobs (pretrain_base, adapt) compute, passed as their --device
      (alter.devices.resolve_device); auto = cuda where torch sees a GPU, else cpu. Any other value than
      cpu makes each training job ask for one unit of the `gpu` resource, so
      `--resources gpu=1` (profiles/gpu-workstation) runs them one at a time while evaluation jobs use
      the CPU cores.
    enum: [auto, cpu, cuda]
    default: cpu
  model:
    $ref: policy.schema.yaml#/$defs/model
    default: {}
  train:
    $ref: policy.schema.yaml#/$defs/train
    default: {}
  eval:
    $ref: policy.schema.yaml#/$defs/eval
    default: {}
  sim:
    $ref: sim.schema.yaml#/$defs/sim
    default: {}
  demos:
    $ref: sim.schema.yaml#/$defs/demos
    default: {}
  adapt:
    $ref: adapt.schema.yaml#/$defs/adapt
    default: {}
  panels:
    $ref: adapt.schema.yaml#/$defs/panels
    default: {}
