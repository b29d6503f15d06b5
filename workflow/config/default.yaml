# Scale 'default': the CPU reproduction that `snakemake --cores 2` runs (budget: two hours, 2 cores).
# Keys and defaults: workflow/schemas/*.schema.yaml (`alter config --scale default` prints all of them).
scale: default
seed: 0
threads: 2
device: cpu

sim:
  robot: Kinova3
  obs: [state]
  # the paper's 1,800-step cap for the source tasks; two-arm 1,200, the budget's (docs/departures.md, caps)
  max_steps: {place_return: 1800, wipe_return: 1800, place_wipe: 1200}

demos:  # 60 expert demos per source task for the base; 60 two-arm demos (budgets 20 and 60 are prefixes)
  source_episodes: {place_return: 60, wipe_return: 60}
  collab_episodes: 60
  action_noise: 0.1  # source demos, DART-style: executed actions drift (AR(1)), recorded ones correct it
  noise_correlation: 0.9
  gripper_noise: 0.03  # and false 2-6 step closes while the expert holds open (docs/simulation.md)
  precise_noise: 0.3  # a third of that noise while lowering/releasing at the goal (docs/policy.md)
  collab_pace: [0.2, 0.35]  # two-arm demos: one arm's approach slowed per demo, so each arm waits for the other
  seed: 0

model:  # low-dimensional `state` view + proprioception, a small DiT trunk (1.36M parameters)
  obs_keys: [state, proprio]
  obs_norm: range  # state and proprio onto [-1, 1] by the source data's min-max, not z-scored (docs/policy.md)
  state_tokens: 4
  state_with_proprio: true
  state_tokenizer: objects  # one MLP per object group (the tray's, the sponge's), 2 tokens each (docs/policy.md)
  cross_attention: true
  d_model: 128
  depth: 2
  heads: 4
  ff_dim: 512
  horizon: 20

train:  # CPU run: peak lr 1e-3 with cosine decay, noise levels centred higher; 10,000 steps of 128 (docs/policy.md)
  steps: 10000
  batch_size: 128
  lr: 0.001
  lr_schedule: cosine
  warmup_steps: 100
  weight_decay: 0.0001
  grad_clip: 10.0
  ema_decay: 0.999
  checkpoint_every: 1000
  log_every: 50
  p_mean: 0.0

eval:
  sampler: euler  # the authors' release's solver: 10 denoiser calls per chunk (docs/departures.md, ODE sampler)
  steps: 10
  replan_every: 10  # the paper's 15 costs the base a third of its wipe-returns (docs/departures.md, replanning)

adapt:  # 1,800 steps of 64 + 64 rows, EMA checkpoints at 600 / 1,200 / 1,800 (docs/method.md, "Adaptation compute")
  retention_weight: 1.0
  zero_head_inputs: false  # ALTER's head: output layer at zero, inputs random (docs/method.md)
  steps: 1800
  collab_batch: 64
  replay_batch: 64
  checkpoint_every: 600
  log_every: 20
  size: L
  sizes: [L]  # the head-size ablation's other sizes do not fit the two hours (docs/departures.md)
  ablation_budget: 20
  budgets: [20, 60]  # the paper's 20 / 40 / 60 without 40: the two hours (docs/departures.md, budgets)
  # the paper's four; ALTER-enc (not the paper's, docs/departures.md) is left out for the two hours:
  # add it to this list (26 more minutes of adaptation, eight more panels) to run it
  methods: [ALTER, FS, FT-mixed, FT-multi]
  # successful rollouts only, but a slot that fails twice keeps its last rollout (counted in the file)
  replay: {episodes_per_task: 30, seed: 401, max_attempts: 2, keep_failed: false, fallback_failed: true}

panels:  # 48 coordination episodes per policy (12 per mode), 24 + 24 source, 8 per selection checkpoint
  selection_episodes: 8
  selection_seed: 201
  coordination_episodes: 48
  ceiling_episodes: 24
  coordination_seed: 301
  source_episodes: 24
  source_seed: 101
  # one process per evaluation job, so Snakemake runs two panels (or a panel beside an adaptation)
  # at once; each panel runs its episodes in lockstep, one batched policy call per round
  workers: 1
  batch_episodes: 16  # groups of 16 episodes: a coordination panel in 3, a source panel in 2 (docs/policy.md)
  selection_batch_episodes: 8  # a selection panel (8 episodes) in one group
