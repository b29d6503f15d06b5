# Scale 'paper'. Keys and defaults: workflow/schemas/config.schema.yaml
scale: paper
seed: 0
threads: 2
