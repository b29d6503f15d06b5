$schema: https://json-schema.org/draft/2020-12/schema
title: Adaptation and evaluation-panel settings
description: >
  Schema fragment for the `adapt` and `panels` sections of a scale file; reference them as
  adapt.schema.yaml#/$defs/adapt and adapt.schema.yaml#/$defs/panels. Defaults are the `default`
  scale (docs/method.md gives every scale's values and how the default ones were sized). Head sizes
  are not config: alter.models.sizing derives them from the base's config.
$defs:
  adapt:
    description: ALTER and its baselines (alter adapt, alter distill, alter select); alter.methods.AdaptConfig.
    type: object
    additionalProperties: false
    default: {}
    properties:
      retention_weight:
        description: lambda_ret, the weight of the replay loss in L = L_coord + lambda_ret L_replay (ALTER).
        type: number
        exclusiveMinimum: 0
        default: 1.0
      steps:
        description: Optimiser steps of every adaptation run (all methods; the paper trains 900k).
        type: integer
        minimum: 1
        default: 1800
      collab_batch:
        description: Two-arm rows per step (pooled over the agents); FT-multi's whole batch.
        type: integer
        minimum: 1
        default: 64
      replay_batch:
        description: Replay rows per step for ALTER, FS and FT-mixed (1:1 with collab_batch in the paper).
        type: integer
        minimum: 1
        default: 64
      checkpoint_every:
        description: EMA checkpoint every this many steps; `alter select` evaluates each (a multiple of log_every).
        type: integer
        minimum: 1
        default: 600
      log_every:
        description: One loss.csv row per this many steps.
        type: integer
        minimum: 1
        default: 20
      size:
        description: Head size of the main comparison; FS is matched to base + this head.
        enum: [XS, S, M, L]
        default: L
      lr:
        description: >
          Peak learning rate of each named method's adaptation (same warm-up and schedule as `train`);
          a method not named trains at train.lr. docs/method.md, "Learning rate per method".
        type: object
        propertyNames: {enum: [ALTER, FS, FT-mixed, FT-multi, ALTER-enc]}
        additionalProperties: {type: number, exclusiveMinimum: 0}
        default: {}
      zero_head_inputs:
        description: >
          ALTER's head starts with its input pathways at zero as well as its output layer (both give
          Delta = 0 at the start; with inputs at zero the head fits more slowly). docs/method.md,
          "The head's initialisation".
        type: boolean
        default: false
      sizes:
        description: Head sizes of the ablation (ALTER and its matched FS at ablation_budget).
        type: array
        items: {enum: [XS, S, M, L]}
        uniqueItems: true
        default: [L]
      ablation_budget:
        description: Two-arm demos (and replay episodes) of the head-size ablation.
        type: integer
        minimum: 1
        default: 20
      budgets:
        description: Two-arm demos per run, each paired with as many replay episodes; nested prefixes of the files.
        type: array
        items: {type: integer, minimum: 1}
        minItems: 1
        uniqueItems: true
        default: [20, 40, 60]
      methods:
        description: >
          Methods of the main comparison: the paper's four, and ALTER-enc, a variant that is not in the
          paper (ALTER whose base observation encoding trains too; docs/departures.md).
        type: array
        items: {enum: [ALTER, FS, FT-mixed, FT-multi, ALTER-enc]}
        uniqueItems: true
        default: [ALTER, FS, FT-mixed, FT-multi]
      replay:
        description: Policy-distilled replay (alter distill) of each source task.
        type: object
        additionalProperties: false
        default: {}
        properties:
          episodes_per_task:
            description: Rollouts kept per source task; the largest budget splits evenly over the tasks (60 -> 30 + 30).
            type: integer
            minimum: 1
            default: 30
          seed:
            description: Seed of the replay rollouts (slot k's env seeds derive from it and k only).
            type: integer
            minimum: 0
            default: 401
          max_attempts:
            description: Rollouts per slot before distillation gives up (successful rollouts only).
            type: integer
            minimum: 1
            default: 20
          keep_failed:
            description: Keep every slot's first rollout, successful or not (the authors kept successes only).
            type: boolean
            default: false
          fallback_failed:
            description: When a slot fails max_attempts times, keep its last (failed) rollout instead of stopping the run; the file and log count these.
            type: boolean
            default: false
  panels:
    description: Evaluation panels (alter evaluate / alter select); each panel seed gives disjoint env seeds.
    type: object
    additionalProperties: false
    default: {}
    properties:
      workers:
        description: Parallel episode processes per evaluation job (Snakemake gives the job as many cores; the default scale uses 1 and runs two jobs at once).
        type: integer
        minimum: 1
        default: 1
      selection_episodes:
        description: place_wipe episodes per saved checkpoint for checkpoint selection (paper 40).
        type: integer
        minimum: 1
        default: 8
      batch_episodes:
        description: >-
          Episodes of a coordination or source panel run in lockstep with one batched policy call per
          round (alter evaluate --batch-episodes; 1 = one at a time). Part of a panel's identity.
        type: integer
        minimum: 1
        default: 16
      selection_batch_episodes:
        description: The same for the selection panels (alter select --batch-episodes).
        type: integer
        minimum: 1
        default: 8
      selection_seed:
        description: Panel seed of checkpoint selection.
        type: integer
        minimum: 0
        default: 201
      coordination_episodes:
        description: Fresh place_wipe episodes of the selected checkpoint (paper 200).
        type: integer
        minimum: 1
        default: 48
      ceiling_episodes:
        description: Episodes of each ceiling-diagnostic panel (the frozen base in the two-arm scene, beside itself or the scripted expert, with or without the partner's objects hidden), drawn from the coordination panel's seed (a panel of another size holds other episodes). Not in the paper.
        type: integer
        minimum: 1
        default: 24
      coordination_seed:
        description: Panel seed of the coordination evaluation.
        type: integer
        minimum: 0
        default: 301
      source_episodes:
        description: Episodes per source task (place_return, wipe_return) for the base and every adapted policy (paper 100).
        type: integer
        minimum: 1
        default: 24
      source_seed:
        description: Panel seed of the source-task evaluations (base and adapted policies alike).
        type: integer
        minimum: 0
        default: 101
