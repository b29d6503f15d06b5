# ALTER reproduction pipeline. `snakemake --cores 2` runs the default scale;
# `--config scale=smoke` or `scale=paper` selects another (workflow/config/SCALE.yaml).
import os
import sys

from snakemake.utils import min_version, validate

from alter.config import load_config
from alter.report.paper import INSTALL_HINT as TEX_HINT, tex_available

min_version("9.0")

# An unknown scale is named with the scales there are (before configfile: would fail on the path).
SCALES = sorted(
    name[: -len(".yaml")]
    for name in os.listdir(os.path.join(workflow.basedir, "workflow/config"))
    if name.endswith(".yaml")
)
if config.get("scale", "default") not in SCALES:
    raise ValueError(
        f"--config scale={config['scale']}: no workflow/config/{config['scale']}.yaml; "
        f"the scales are {', '.join(SCALES)} (or add a YAML file there)"
    )


configfile: f"workflow/config/{config.get('scale', 'default')}.yaml"


validate(config, "workflow/schemas/config.schema.yaml")


report: "workflow/report/workflow.rst"


SCALE = config["scale"]
# The alter commands read workflow/config/SCALE.yaml themselves: an override given with
# --config (other than scale) would reach Snakemake but not them, so it is refused.
SCALE_FILE = load_config(
    os.path.join(workflow.basedir, f"workflow/config/{SCALE}.yaml")
)
OVERRIDDEN = sorted(
    key
    for key in set(config) | set(SCALE_FILE)
    if config.get(key) != SCALE_FILE.get(key)
)
if OVERRIDDEN:
    raise ValueError(
        f"--config {', '.join(OVERRIDDEN)}: only scale=NAME can be set on the command line; "
        f"edit workflow/config/{SCALE}.yaml (or copy it to a new scale) instead"
    )
RESULTS = f"results/{SCALE}"
LOGS = f"results/{SCALE}/logs"


include: "workflow/rules/common.smk"
include: "workflow/rules/demos.smk"
include: "workflow/rules/base.smk"
include: "workflow/rules/adapt.smk"
include: "workflow/rules/hardware.smk"
include: "workflow/rules/report.smk"


# The report needs TeX; without it everything else still runs and this says what to install.
REPORT = [rules.paper.output] if tex_available() else []
if not REPORT:
    print(
        f"TeX not found: skipping the report (rule paper); {TEX_HINT}", file=sys.stderr
    )


rule all:
    default_target: True
    input:
        expand(f"{RESULTS}/eval/base/source_{{task}}.json", task=SOURCE_TASKS),
        rules.collab_demos.output,
        expand(f"{RESULTS}/eval/{{run}}/coordination.json", run=RUNS),
        expand(
            f"{RESULTS}/eval/{{run}}/source_{{task}}.json", run=RUNS, task=SOURCE_TASKS
        ),
        f"{RESULTS}/eval/hardware/summary.json",
        rules.tables.output,
        rules.figures.output,
        rules.metrics.output,
        REPORT,


localrules:
    all,
    tables,
    figures,
    paper,
    metrics,
