# ALTER reproduction pipeline. `snakemake --cores 2` runs the default scale;
# `--config scale=smoke` or `scale=paper` selects another (workflow/config/SCALE.yaml).
import os

from snakemake.utils import min_version, validate

min_version("9.0")


configfile: f"workflow/config/{config.get('scale', 'default')}.yaml"


validate(config, "workflow/schemas/config.schema.yaml")

SCALE = config["scale"]
RESULTS = f"results/{SCALE}"
LOGS = f"results/{SCALE}/logs"


include: "workflow/rules/hardware.smk"
include: "workflow/rules/report.smk"


rule all:
    default_target: True
    input:
        f"{RESULTS}/eval/hardware/summary.json",
        rules.tables.output,
        rules.figures.output,


localrules:
    all,
    hardware_trials,
    tables,
    figures,
