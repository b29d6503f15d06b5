# Scale 'smoke': CI, every stage on tiny settings in minutes; exercises the RGB path too.
# Keys and defaults: workflow/schemas/*.schema.yaml (`alter config --scale smoke` prints all of them).
scale: smoke
seed: 0
threads: 2
device: cpu

sim:  # 32 x 32 images so the RGB path runs in CI; short caps keep failing rollouts short
  robot: Kinova3
  obs: [state, rgb]
  image_size: 32
  max_steps: {place_return: 200, wipe_return: 300, place_wipe: 300}

demos:
  source_episodes: {place_return: 4, wipe_return: 2}
  collab_episodes: 4
  collab_pace: [0.8, 1.0]  # the pace path at a mild slowdown: paced demos as slow as the default's outgrow the 300-step cap
  seed: 0

model:  # base denoiser: 32 x 32 images (1 image token) + state + proprio, a tiny trunk
  obs_keys: [rgb, state, proprio]
  obs_norm: range  # as the default scale
  image_size: 32
  resnet_width: 16
  state_tokens: 2
  d_model: 32
  depth: 1
  heads: 2
  ff_dim: 64
  horizon: 20

train:
  steps: 20
  batch_size: 8
  checkpoint_every: 10
  log_every: 5

eval:
  sampler: heun
  steps: 3
  replan_every: 15
  max_steps: 60  # a few replans: the smoke policy is not trained to succeed

adapt:  # 4 steps per run; the smoke base never succeeds, so its failed rollouts are kept as replay
  retention_weight: 1.0
  zero_head_inputs: false  # ALTER's head: output layer at zero, inputs random (docs/method.md)
  steps: 4
  collab_batch: 8
  replay_batch: 8
  checkpoint_every: 2
  log_every: 1
  size: L
  sizes: [XS, L]  # one ablation size keeps CI short; the paper scale runs all four (default: L only)
  ablation_budget: 2
  budgets: [2]
  methods: [ALTER, FS, FT-mixed, FT-multi, ALTER-enc]  # ALTER-enc: not the paper's (docs/departures.md)
  replay: {episodes_per_task: 2, seed: 401, max_attempts: 1, keep_failed: true}

panels:
  selection_episodes: 2
  selection_seed: 201
  coordination_episodes: 2
  ceiling_episodes: 2
  coordination_seed: 301
  source_episodes: 2
  source_seed: 101
  workers: 1  # a second worker process costs more start-up than two tiny episodes
