# the summary JSON's format (its checksum): a new one remakes the summary
from alter.data.layout import RESULTS_VERSION


rule hardware_trials:
    """Validate the logged xArm7 trials and summarise them per method and task."""
    input:
        "data/hardware/trials.csv",
    output:
        f"{RESULTS}/eval/hardware/summary.json",
    log:
        f"{LOGS}/hardware_trials.log",
    conda:
        "../envs/alter.yaml"
    params:
        results_version=RESULTS_VERSION,
    shell:
        "alter hardware validate --log {input} --out {output} > {log} 2>&1"
