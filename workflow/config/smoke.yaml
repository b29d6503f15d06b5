# Scale 'smoke': CI, every stage on tiny settings in minutes; exercises the RGB path too.
# Keys and defaults: workflow/schemas/*.schema.yaml (`alter config --scale smoke` prints all of them).
scale: smoke
seed: 0
threads: 2

model:  # base denoiser: 32 x 32 images (1 image token) + state + proprio, a tiny trunk
  obs_keys: [rgb, state, proprio]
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
