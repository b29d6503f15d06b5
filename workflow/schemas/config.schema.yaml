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
    enum: [smoke, default, paper]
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
  panels:
    description: >
      Evaluation panels: fixed lists of (seed, mode) drawn from a panel seed, identical for every
      method. The seeds keep panels disjoint from each other (and from the demonstrations' seeds).
    type: object
    additionalProperties: false
    default: {}
    properties:
      source_episodes:
        description: Episodes per source task (place_return, wipe_return) for the base and every adapted policy.
        type: integer
        minimum: 1
        default: 50
      source_seed: {description: Panel seed of the source panels., type: integer, minimum: 0, default: 101}
      workers: {description: Parallel episode processes per evaluation job., type: integer, minimum: 1, default: 2}
