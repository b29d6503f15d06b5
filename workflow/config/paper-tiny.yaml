# Scale 'paper-tiny': the paper scale's architecture and RGB observations through every stage of the
# DAG on a CPU, with tiny steps, demo counts and panels (README, "Scales"; tests/workflow/test_paper_tiny.py).
# It proves the RGB path of every rule (128 x 128 cameras, ResNet-18 width 64, no `state` view), which
# the default scale (state only) does not run. Every value that differs from paper.yaml says so; the
# rest is paper.yaml's. Keys and defaults: workflow/schemas/*.schema.yaml
# (`alter config --scale paper-tiny` prints all of them). Its success rates mean nothing.
scale: paper-tiny
seed: 0
threads: 2  # paper 8: two cores
device: auto  # as paper.yaml: on a CPU this is cpu

sim:  # the paper's 128 x 128 shoulder cameras and 1,800-step caps (demos stop at success; rollouts use eval.max_steps)
  robot: Kinova3
  obs: [state, rgb]
  image_size: 128
  max_steps: {place_return: 1800, wipe_return: 1800, place_wipe: 1800}

demos:
  source_episodes: {place_return: 2, wipe_return: 2}  # paper 200 + 200
  collab_episodes: 2  # paper 60; the largest budget below
  collab_pace: [0.2, 0.35]  # as paper.yaml
  seed: 0

model:  # as paper.yaml: one 128 x 128 shoulder camera + proprioception, 17.4 M parameters
  obs_keys: [rgb, proprio]
  image_size: 128
  resnet_width: 64
  proprio_dim: 13
  d_model: 256
  depth: 3
  heads: 8
  ff_dim: 1024
  horizon: 20

train:  # AdamW, constant lr, no EMA warm-up as paper.yaml
  steps: 4  # paper 900k
  batch_size: 8  # paper 512
  lr: 0.0002
  weight_decay: 0.0001
  grad_clip: 10.0
  ema_decay: 0.999
  ema_warmup: false
  checkpoint_every: 2  # paper 100k (two checkpoints, as the paper saves several)
  log_every: 1  # paper 1,000

eval:  # the paper's sampler (Karras Algorithm 1, Heun), replan every 15
  sampler: heun
  steps: 3  # paper 50 (99 denoiser calls per chunk): 5 calls run the same code and cost 1/20
  replan_every: 15
  max_steps: 30  # paper 1,800: two chunks per episode (the tiny policy is not trained to succeed)

adapt:
  retention_weight: 1.0
  zero_head_inputs: false  # ALTER's head: output layer at zero, inputs random (docs/method.md)
  steps: 2  # paper 900k
  collab_batch: 4  # paper 256
  replay_batch: 4  # paper 256
  checkpoint_every: 1  # paper 100k (two checkpoints per run for selection to choose from)
  log_every: 1  # paper 1,000
  size: L
  sizes: [XS, S, M, L]  # as paper.yaml: the whole head-size ablation
  ablation_budget: 2  # paper 20 (the smallest budget, as there)
  budgets: [2]  # paper 20 / 40 / 60: one budget (more budgets add jobs of the same rules, not code paths)
  methods: [ALTER, FS, FT-mixed, FT-multi]
  # paper 30 per task, 20 attempts, successes only: the tiny base never succeeds, so its first rollouts are kept
  replay: {episodes_per_task: 1, seed: 401, max_attempts: 1, keep_failed: true}

panels:  # paper 40 / 200 / 48 / 100 episodes: two per panel, run in one batched group
  selection_episodes: 2
  selection_seed: 201
  coordination_episodes: 2
  ceiling_episodes: 2
  coordination_seed: 301
  source_episodes: 2
  source_seed: 101
  workers: 1  # paper 8: a second worker process costs more start-up than two tiny episodes
