$schema: https://json-schema.org/draft/2020-12/schema
title: Diffusion-policy settings
description: >
  Schema fragment for the `model`, `train` and `eval` sections of a scale file; reference them as
  policy.schema.yaml#/$defs/model (and /train, /eval). A key a scale file leaves out takes the default
  given here, which is the dataclass default in src/alter/models/config.py (ModelConfig, TrainConfig,
  EvalConfig; tests/test_train.py checks that they agree); each scale's own values are in
  workflow/config/SCALE.yaml.
$defs:
  model:
    description: Base denoiser (observation tokenisers + DiT trunk), alter.models.config.ModelConfig.
    type: object
    additionalProperties: false
    default: {}
    properties:
      obs_keys:
        description: Which of the agent's own observations the policy sees.
        type: array
        items: {enum: [rgb, state, proprio]}
        minItems: 1
        uniqueItems: true
        default: [state, proprio]
      image_size: {description: Square RGB input in pixels; (size/32)^2 image tokens., type: integer, minimum: 32, default: 128}
      resnet_width: {description: ResNet-18 stem width (64 = standard ResNet-18); a multiple of 16., type: integer, minimum: 16, multipleOf: 16, default: 64}
      state_dim: {description: Length of the `state` vector (0 = take it from the data)., type: integer, minimum: 0, default: 0}
      proprio_dim: {description: Length of the `proprio` vector (0 = take it from the data)., type: integer, minimum: 0, default: 0}
      obs_norm: {description: "How `state` and `proprio` are scaled - zscore (mean / std) or range (the training data's min-max onto [-1, 1]); actions are always z-scored.", enum: [zscore, range], default: zscore}
      state_tokens: {description: Tokens made from the `state` vector by its MLP tokeniser., type: integer, minimum: 1, default: 4}
      state_with_proprio: {description: "The state tokeniser also reads proprio, so its first layer can form object-minus-gripper offsets.", type: boolean, default: false}
      state_tokenizer: {description: "mlp (one MLP reads the whole state) or objects (one MLP per object group - the tray's, the sponge's - each making state_tokens / 2 tokens).", enum: [mlp, objects], default: mlp}
      state_groups: {description: "Indices into `state` of each object group of the objects tokeniser; filled at pretraining from the state layout (leave empty).", type: array, items: {type: array, items: {type: integer, minimum: 0}}, default: []}
      d_model: {description: Transformer width., type: integer, minimum: 8, default: 128}
      depth: {description: Encoder blocks (= decoder blocks)., type: integer, minimum: 1, default: 2}
      heads: {description: Attention heads (must divide d_model)., type: integer, minimum: 1, default: 4}
      ff_dim: {description: Feed-forward width., type: integer, minimum: 8, default: 512}
      horizon: {description: Prediction horizon H (action-chunk length)., type: integer, minimum: 1, default: 20}
      action_dim: {description: Per-agent action size (6-D delta pose + gripper)., type: integer, const: 7, default: 7}
      noise_embed_dim: {description: Fourier features of c_noise before the noise MLP (even)., type: integer, minimum: 2, multipleOf: 2, default: 16}
      cross_attention: {description: Decoder blocks also attend to the encoder tokens., type: boolean, default: false}
      dropout: {description: Dropout in attention and feed-forward layers., type: number, minimum: 0, maximum: 1, default: 0.0}
      sigma_data: {description: EDM sigma_data (actions are z-scored)., type: number, exclusiveMinimum: 0, default: 1.0}
  train:
    description: One training run (alter.train.train), alter.models.config.TrainConfig.
    type: object
    additionalProperties: false
    default: {}
    properties:
      steps: {description: Optimiser steps., type: integer, minimum: 1, default: 3000}
      batch_size: {description: Samples per step., type: integer, minimum: 1, default: 256}
      lr: {description: AdamW learning rate (peak with a schedule)., type: number, exclusiveMinimum: 0, default: 0.0002}
      lr_schedule: {description: "constant (the paper) or cosine (decays to 0 at the last step).", enum: [constant, cosine], default: constant}
      warmup_steps: {description: Linear learning-rate warm-up steps., type: integer, minimum: 0, default: 0}
      weight_decay: {description: AdamW weight decay., type: number, minimum: 0, default: 0.0001}
      grad_clip: {description: Gradient clipping (global norm)., type: number, exclusiveMinimum: 0, default: 10.0}
      ema_decay: {description: EMA decay of the weights., type: number, minimum: 0, maximum: 1, default: 0.999}
      ema_warmup: {description: "Warm the EMA up: decay_n = min(ema_decay, (1 + n) / (10 + n)).", type: boolean, default: true}
      checkpoint_every: {description: EMA checkpoint and resumable state every this many steps (a multiple of log_every)., type: integer, minimum: 1, default: 500}
      log_every: {description: One loss.csv row per this many steps., type: integer, minimum: 1, default: 50}
      cond_dropout: {description: Classifier-free guidance - drop the observation with this probability (0 = off)., type: number, minimum: 0, maximum: 1, default: 0.0}
      random_crop: {description: Random resized crop (area 0.8-1.0) of training images., type: boolean, default: true}
      p_mean: {description: "Training noise levels: ln sigma ~ N(p_mean, p_std^2).", type: number, default: -1.2}
      p_std: {description: See p_mean., type: number, exclusiveMinimum: 0, default: 1.2}
      amp: {description: "Precision of a training step on a CUDA device (alter.devices) - auto (TF32 matmuls, forward and loss under bf16 autocast where the GPU supports bf16), tf32 (TF32, no autocast) or fp32 (float32 throughout). The CPU always computes in float32.", enum: [auto, tf32, fp32], default: auto}
  eval:
    description: Receding-horizon execution and the ODE sampler, alter.models.config.EvalConfig.
    type: object
    additionalProperties: false
    default: {}
    properties:
      sampler: {description: "ODE solver: heun (Karras Algorithm 1) or euler.", enum: [heun, euler], default: heun}
      steps: {description: Sampler steps N (Heun makes 2N - 1 denoiser calls)., type: integer, minimum: 1, default: 10}
      guidance: {description: Classifier-free guidance weight (1 = off)., type: number, minimum: 0, default: 1.0}
      noise_scale: {description: "Initial sampler noise as a fraction of sigma_max (1 = the exact sampler, 0 = one deterministic chunk).", type: number, minimum: 0, maximum: 1, default: 1.0}
      replan_every: {description: Actions executed from each chunk before replanning., type: integer, minimum: 1, default: 15}
      max_steps: {description: Episode cap in env steps (null = the env's own cap)., type: [integer, "null"], minimum: 1, default: null}
