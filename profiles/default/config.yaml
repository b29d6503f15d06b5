# Loaded automatically by `snakemake` run from the repository root.
cores: 2
rerun-incomplete: true
keep-going: false
printshellcmds: true
latency-wait: 10
