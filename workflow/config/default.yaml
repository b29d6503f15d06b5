# Scale 'default'. Keys and defaults: workflow/schemas/config.schema.yaml
scale: default
seed: 0
threads: 2
