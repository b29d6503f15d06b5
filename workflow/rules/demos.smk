rule expert_demos:
    """Scripted single-arm expert demonstrations of a source task (the base policy's training data)."""
    output:
        f"data/demos/{SCALE}/source/{{task}}.hdf5",
    log:
        f"{LOGS}/expert_demos_{{task}}.log",
    wildcard_constraints:
        task="|".join(SOURCE_TASKS),
    conda:
        "../envs/alter.yaml"
    params:
        scale=SCALE,
        settings=options_param(demo_options),
        data_version=DATA_VERSION,
    shell:
        "alter demos --task {wildcards.task} --scale {params.scale} --out {output} > {log} 2>&1"


rule collab_demos:
    """Scripted two-arm demonstrations of TwoArmPlaceWipe; the budgets are its nested prefixes."""
    output:
        f"data/demos/{SCALE}/collab.hdf5",
    log:
        f"{LOGS}/collab_demos.log",
    conda:
        "../envs/alter.yaml"
    params:
        task=COLLAB_TASK,
        scale=SCALE,
        settings=options_param(demo_options, COLLAB_TASK),
        data_version=DATA_VERSION,
    shell:
        "alter demos --task {params.task} --scale {params.scale} --out {output} > {log} 2>&1"
