# Scale 'smoke'. Keys and defaults: workflow/schemas/config.schema.yaml
scale: smoke
seed: 0
threads: 2
