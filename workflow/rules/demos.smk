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
        episodes=lambda wildcards: config["demos"]["source_episodes"][wildcards.task],
        seed=config["demos"]["seed"],
        action_noise=config["demos"]["action_noise"],
        noise_correlation=config["demos"]["noise_correlation"],
        gripper_noise=config["demos"]["gripper_noise"],
        precise_noise=config["demos"]["precise_noise"],
        obs=",".join(config["sim"]["obs"]),
        image_size=config["sim"]["image_size"],
        robot=config["sim"]["robot"],
        max_steps=lambda wildcards: config["sim"]["max_steps"][wildcards.task],
        data_version=DATA_VERSION,
    shell:
        "alter demos --task {wildcards.task} --episodes {params.episodes} --seed {params.seed}"
        " --obs {params.obs} --image-size {params.image_size} --robot {params.robot}"
        " --max-steps {params.max_steps} --action-noise {params.action_noise}"
        " --noise-correlation {params.noise_correlation} --gripper-noise {params.gripper_noise}"
        " --precise-noise {params.precise_noise} --out {output} > {log} 2>&1"


rule collab_demos:
    """Scripted two-arm demonstrations of TwoArmPlaceWipe; the budgets are its nested prefixes."""
    output:
        f"data/demos/{SCALE}/collab.hdf5",
    log:
        f"{LOGS}/collab_demos.log",
    conda:
        "../envs/alter.yaml"
    params:
        episodes=config["demos"]["collab_episodes"],
        seed=config["demos"]["seed"],
        obs=",".join(config["sim"]["obs"]),
        image_size=config["sim"]["image_size"],
        robot=config["sim"]["robot"],
        max_steps=config["sim"]["max_steps"][COLLAB_TASK],
        pace=(
            f"--pace {config['demos']['collab_pace'][0]} {config['demos']['collab_pace'][1]}"
            if config["demos"]["collab_pace"]
            else ""
        ),
        data_version=DATA_VERSION,
    shell:
        "alter demos --task place_wipe --episodes {params.episodes} --seed {params.seed}"
        " --obs {params.obs} --image-size {params.image_size} --robot {params.robot}"
        " --max-steps {params.max_steps} {params.pace} --out {output} > {log} 2>&1"
