rule distill_replay:
    """Policy-distilled replay: rollouts of the frozen base policy in a source task."""
    input:
        rules.pretrain_base.output.model,
    output:
        f"data/replay/{SCALE}/{{task}}.hdf5",
    log:
        f"{LOGS}/distill_replay_{{task}}.log",
    wildcard_constraints:
        task="|".join(SOURCE_TASKS),
    conda:
        "../envs/alter.yaml"
    threads: config["panels"]["workers"]
    params:
        policy=lambda wildcards, input: os.path.dirname(input[0]),
        scale=SCALE,
        settings=options_param(replay_options),
        data_version=DATA_VERSION,
    shell:
        "alter distill --policy {params.policy} --task {wildcards.task} --scale {params.scale}"
        " --out {output} > {log} 2>&1"


rule adapt:
    """One adaptation run: ALTER's coordination head or a baseline, on the first {budget} demos."""
    input:
        base=rules.pretrain_base.output.model,
        collab=rules.collab_demos.output,
        replay=replay_inputs,
    output:
        f"{RESULTS}/models/{{method}}/{{size}}/{{budget}}/train.json",
    log:
        f"{LOGS}/adapt_{{method}}_{{size}}_{{budget}}.log",
    wildcard_constraints:
        method="|".join(METHOD_NAMES),
        size="|".join([*SIZES, FULL]),
        budget=r"\d+",
    conda:
        "../envs/alter.yaml"
    threads: 1
    resources:
        gpu=TRAINING_GPUS,
    params:
        base=lambda wildcards, input: os.path.dirname(input.base),
        out=lambda wildcards, output: os.path.dirname(output[0]),
        replay=lambda wildcards, input: (
            f"--replay {' '.join(input.replay)}" if input.replay else ""
        ),
        size=lambda wildcards: (
            "" if wildcards.size == "full" else f"--size {wildcards.size}"
        ),
        scale=SCALE,
        seed=config["seed"],
        device=DEVICE,
        settings=adapt_settings,
    shell:
        "alter adapt --method {wildcards.method} --base {params.base} --collab {input.collab}"
        " --budget {wildcards.budget} {params.replay} {params.size} --scale {params.scale}"
        " --seed {params.seed} --threads {threads} --device {params.device} --restart-changed"
        " --out {params.out} > {log} 2>&1"


rule select_checkpoint:
    """The saved EMA checkpoint with the highest coordination success on the selection panel."""
    input:
        rules.adapt.output,
    output:
        selection=f"{RESULTS}/eval/{{method}}/{{size}}/{{budget}}/selection.json",
        policy=f"{RESULTS}/models/{{method}}/{{size}}/{{budget}}/selected/model.safetensors",
    log:
        f"{LOGS}/select_{{method}}_{{size}}_{{budget}}.log",
    conda:
        "../envs/alter.yaml"
    threads: config["panels"]["workers"]
    params:
        run=lambda wildcards, input: os.path.dirname(input[0]),
        export=lambda wildcards, output: os.path.dirname(output.policy),
        scale=SCALE,
        settings=panel_param("selection", COLLAB_TASK),
    shell:
        "alter select --run {params.run} --scale {params.scale} --export {params.export}"
        " --out {output.selection} > {log} 2>&1"


rule eval_coord:
    """The selected policy on the final two-arm coordination panel."""
    input:
        rules.select_checkpoint.output.policy,
    output:
        f"{RESULTS}/eval/{{method}}/{{size}}/{{budget}}/coordination.json",
    log:
        f"{LOGS}/eval_coord_{{method}}_{{size}}_{{budget}}.log",
    conda:
        "../envs/alter.yaml"
    threads: config["panels"]["workers"]
    params:
        policy=lambda wildcards, input: os.path.dirname(input[0]),
        task=COLLAB_TASK,
        scale=SCALE,
        panel="coordination",
        partner="",
        settings=panel_param("coordination", COLLAB_TASK),
        panel_version=PANEL_VERSION,
    shell:
        EVALUATE


rule eval_source:
    """The selected policy, coordination head active, on a source panel (retention)."""
    input:
        rules.select_checkpoint.output.policy,
    output:
        f"{RESULTS}/eval/{{method}}/{{size}}/{{budget}}/source_{{task}}.json",
    log:
        f"{LOGS}/eval_source_{{method}}_{{size}}_{{budget}}_{{task}}.log",
    wildcard_constraints:
        task="|".join(SOURCE_TASKS),
    conda:
        "../envs/alter.yaml"
    threads: config["panels"]["workers"]
    params:
        policy=lambda wildcards, input: os.path.dirname(input[0]),
        task=lambda wildcards: wildcards.task,
        scale=SCALE,
        panel="source",
        partner="",
        settings=panel_param("source"),
        panel_version=PANEL_VERSION,
    shell:
        EVALUATE
