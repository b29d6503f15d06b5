rule tables:
    """The paper's tables as booktabs .tex and .csv, from the results JSON files only."""
    input:
        hardware=f"{RESULTS}/eval/hardware/summary.json",
        reference="data/reference/paper.csv",
        runs=expand(
            f"{RESULTS}/eval/{{run}}/{{panel}}.json",
            run=RUNS,
            panel=[
                "coordination",
                "selection",
                "source_place_return",
                "source_wipe_return",
            ],
        ),
        base=expand(f"{RESULTS}/eval/base/source_{{task}}.json", task=SOURCE_TASKS),
    output:
        expand(
            f"{RESULTS}/tables/{{table}}.{{ext}}",
            table=["hardware", "coordination", "retention", "head_size"],
            ext=["tex", "csv"],
        ),
    log:
        f"{LOGS}/tables.log",
    conda:
        "../envs/alter.yaml"
    params:
        scale=SCALE,
        out=lambda wildcards, output: os.path.dirname(output[0]),
        results=lambda wildcards, input: os.path.dirname(
            os.path.dirname(os.path.dirname(input.hardware))
        ),
        runs=" ".join(RUNS),
        size=ADAPT["size"],
        budget=ADAPT["ablation_budget"],
    shell:
        "alter tables --scale {params.scale} --hardware {input.hardware} --reference {input.reference}"
        " --results {params.results} --runs {params.runs} --primary-size {params.size}"
        " --ablation-budget {params.budget} --out {params.out} > {log} 2>&1"


rule figures:
    """The paper's figures as PDF and PNG (byte-identical on rerun)."""
    input:
        hardware=f"{RESULTS}/eval/hardware/summary.json",
        reference="data/reference/paper.csv",
        runs=expand(
            f"{RESULTS}/eval/{{run}}/{{panel}}.json",
            run=RUNS,
            panel=[
                "coordination",
                "selection",
                "source_place_return",
                "source_wipe_return",
            ],
        ),
        base=expand(f"{RESULTS}/eval/base/source_{{task}}.json", task=SOURCE_TASKS),
    output:
        expand(
            f"{RESULTS}/figures/{{figure}}.{{ext}}",
            figure=["hardware", "coordination", "retention", "head_size"],
            ext=["pdf", "png"],
        ),
    log:
        f"{LOGS}/figures.log",
    conda:
        "../envs/alter.yaml"
    params:
        scale=SCALE,
        out=lambda wildcards, output: os.path.dirname(output[0]),
        results=lambda wildcards, input: os.path.dirname(
            os.path.dirname(os.path.dirname(input.hardware))
        ),
        runs=" ".join(RUNS),
        size=ADAPT["size"],
        budget=ADAPT["ablation_budget"],
    shell:
        "alter figures --scale {params.scale} --hardware {input.hardware} --reference {input.reference}"
        " --results {params.results} --runs {params.runs} --primary-size {params.size}"
        " --ablation-budget {params.budget} --out {params.out} > {log} 2>&1"


rule paper:
    """The LaTeX reproduction report, built with latexmk from the generated tables and figures."""
    input:
        source="paper/alter-reproduction.tex",
        tables=rules.tables.output,
        figures=rules.figures.output,
    output:
        f"paper/build/{SCALE}/alter-reproduction.pdf",
    log:
        f"{LOGS}/paper.log",
    conda:
        "../envs/alter.yaml"
    params:
        scale=SCALE,
        results=lambda wildcards, input: os.path.dirname(
            os.path.dirname(input.tables[0])
        ),
    shell:
        "alter paper --scale {params.scale} --source {input.source} --results {params.results}"
        " --out {output} > {log} 2>&1"


rule metrics:
    """Key success rates in one flat JSON: what `dvc metrics show` reports."""
    input:
        hardware=f"{RESULTS}/eval/hardware/summary.json",
        runs=rules.tables.input.runs,
        base=rules.tables.input.base,
    output:
        f"{RESULTS}/metrics.json",
    log:
        f"{LOGS}/metrics.log",
    conda:
        "../envs/alter.yaml"
    params:
        scale=SCALE,
        results=lambda wildcards, input: os.path.dirname(
            os.path.dirname(os.path.dirname(input.hardware))
        ),
        runs=" ".join(RUNS),
    shell:
        "alter metrics --scale {params.scale} --hardware {input.hardware} --results {params.results}"
        " --runs {params.runs} --out {output} > {log} 2>&1"
