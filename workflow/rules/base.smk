rule pretrain_base:
    """The base EDM diffusion policy, trained on the scripted single-arm demonstrations."""
    input:
        expand(f"data/demos/{SCALE}/source/{{task}}.hdf5", task=SOURCE_TASKS),
    output:
        model=f"{RESULTS}/models/base/model.safetensors",
        config=f"{RESULTS}/models/base/config.json",
    log:
        f"{LOGS}/pretrain_base.log",
    conda:
        "../envs/alter.yaml"
    threads: config["threads"]
    resources:
        gpu=TRAINING_GPUS,
    params:
        scale=SCALE,
        seed=config["seed"],
        device=DEVICE,
        out=lambda wildcards, output: os.path.dirname(output.model),
        settings=settings("model", "train", "eval"),
    shell:
        "alter pretrain --data {input} --scale {params.scale} --seed {params.seed}"
        " --threads {threads} --device {params.device} --restart-changed --out {params.out}"
        " > {log} 2>&1"


rule eval_base:
    """The base policy on a source panel (the reference for retention)."""
    input:
        rules.pretrain_base.output.model,
    output:
        f"{RESULTS}/eval/base/source_{{task}}.json",
    log:
        f"{LOGS}/eval_base_{{task}}.log",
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


rule eval_ceiling:
    """The ceiling diagnostic: the frozen base in the two-arm scene, beside itself or the scripted expert."""
    input:
        rules.pretrain_base.output.model,
    output:
        f"{RESULTS}/eval/ceiling/{{partner}}.json",
    log:
        f"{LOGS}/eval_ceiling_{{partner}}.log",
    wildcard_constraints:
        partner="|".join(CEILING_PARTNERS),
    conda:
        "../envs/alter.yaml"
    threads: 1
    params:
        policy=lambda wildcards, input: os.path.dirname(input[0]),
        task=COLLAB_TASK,
        scale=SCALE,
        panel="ceiling",
        partner=lambda wildcards: f"--partner {wildcards.partner}",
        settings=panel_param("ceiling", COLLAB_TASK),
        panel_version=PANEL_VERSION,
    shell:
        EVALUATE
