rule tables:
    """The paper's tables as booktabs .tex and .csv, from the results JSON files only."""
    input:
        hardware=f"{RESULTS}/eval/hardware/summary.json",
        reference="data/reference/paper.csv",
    output:
        tex=f"{RESULTS}/tables/hardware.tex",
        csv=f"{RESULTS}/tables/hardware.csv",
    log:
        f"{LOGS}/tables.log",
    conda:
        "../envs/alter.yaml"
    params:
        scale=SCALE,
        out=lambda wildcards, output: os.path.dirname(output.tex),
    shell:
        "alter tables --scale {params.scale} --hardware {input.hardware} --reference {input.reference}"
        " --out {params.out} > {log} 2>&1"


rule figures:
    """The paper's figures as PDF and PNG (byte-identical on rerun)."""
    input:
        hardware=f"{RESULTS}/eval/hardware/summary.json",
        reference="data/reference/paper.csv",
    output:
        pdf=f"{RESULTS}/figures/hardware.pdf",
        png=f"{RESULTS}/figures/hardware.png",
    log:
        f"{LOGS}/figures.log",
    conda:
        "../envs/alter.yaml"
    params:
        scale=SCALE,
        out=lambda wildcards, output: os.path.dirname(output.pdf),
    shell:
        "alter figures --scale {params.scale} --hardware {input.hardware} --reference {input.reference}"
        " --out {params.out} > {log} 2>&1"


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
    output:
        f"{RESULTS}/metrics.json",
    log:
        f"{LOGS}/metrics.log",
    conda:
        "../envs/alter.yaml"
    params:
        scale=SCALE,
    shell:
        "alter metrics --scale {params.scale} --hardware {input.hardware} --out {output} > {log} 2>&1"
