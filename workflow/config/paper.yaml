# Scale 'paper': the paper's exact hyperparameters (for GPUs; see README, "Scaling out").
# Keys and defaults: workflow/schemas/*.schema.yaml (`alter config --scale paper` prints all of them).
scale: paper
seed: 0
threads: 8
device: auto  # training on a GPU where there is one (README, "Scaling out")

sim:  # 128 x 128 shoulder cameras; the paper's 1,800-step cap
  robot: Kinova3
  obs: [state, rgb]
  image_size: 128
  max_steps: {place_return: 1800, wipe_return: 1800, place_wipe: 1800}

demos:  # 400 expert demos for the base (the paper used 400 of 600); 60 two-arm demos
  source_episodes: {place_return: 200, wipe_return: 200}
  collab_episodes: 60
  collab_pace: [0.2, 0.35]  # scripted stand-in for the timing of the paper's collected demos: each arm waits for the other
  seed: 0

model:  # one 128 x 128 shoulder camera + proprioception: 17,446,215 parameters with a 13-D proprio
  obs_keys: [rgb, proprio]
  image_size: 128
  resnet_width: 64
  proprio_dim: 13
  d_model: 256
  depth: 3
  heads: 8
  ff_dim: 1024
  horizon: 20

train:  # AdamW, constant lr, 900k steps, EMA checkpoints every 100k
  steps: 900000
  batch_size: 512
  lr: 0.0002
  weight_decay: 0.0001
  grad_clip: 10.0
  ema_decay: 0.999
  ema_warmup: false
  checkpoint_every: 100000
  log_every: 1000

eval:  # Karras Algorithm 1, 50 steps; replan every 15 env steps; 1,800-step cap
  sampler: heun
  steps: 50
  replan_every: 15
  max_steps: 1800

adapt:  # 900k steps, EMA checkpoints every 100k, 256 two-arm + 256 replay samples per step
  retention_weight: 1.0
  zero_head_inputs: false  # ALTER's head: output layer at zero, inputs random (docs/method.md)
  steps: 900000
  collab_batch: 256
  replay_batch: 256
  checkpoint_every: 100000
  log_every: 1000
  size: L
  sizes: [XS, S, M, L]
  ablation_budget: 20
  budgets: [20, 40, 60]
  methods: [ALTER, FS, FT-mixed, FT-multi]
  replay: {episodes_per_task: 30, seed: 401, max_attempts: 20, keep_failed: false}

panels:  # selection on 40 episodes, then 200 coordination and 100 + 100 source episodes
  selection_episodes: 40
  selection_seed: 201
  coordination_episodes: 200
  ceiling_episodes: 48
  coordination_seed: 301
  source_episodes: 100
  source_seed: 101
  workers: 8
