# `snakemake --report FILE.html` collects the outputs flagged with report() below (captions in
# workflow/report/); `make report` writes results/SCALE/report.html.
TABLES = ["hardware", "coordination", "subgoals", "retention", "head_size", "ceiling"]
FIGURES = ["hardware", "coordination", "retention", "head_size", "learning_curves"]


rule tables:
    """The paper's tables as booktabs .tex and .csv, from the results JSON files only."""
    input:
        **report_inputs("hardware", "reference", "runs", "base", "ceiling"),
    output:
        report(
            expand(f"{RESULTS}/tables/{{table}}.csv", table=TABLES),
            caption="../report/tables.rst",
            category="Tables",
        ),
        expand(f"{RESULTS}/tables/{{table}}.tex", table=TABLES),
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
        " --ablation-budget {params.budget} --ceiling {input.ceiling} --out {params.out} > {log} 2>&1"


rule figures:
    """The paper's figures as PDF and PNG (byte-identical on rerun)."""
    input:
        **report_inputs("hardware", "reference", "runs", "base"),
    output:
        [
            report(
                f"{RESULTS}/figures/{figure}.png",
                caption=f"../report/{figure}.rst",
                category="Figures",
                labels={"figure": figure},
            )
            for figure in FIGURES
        ],
        expand(f"{RESULTS}/figures/{{figure}}.pdf", figure=FIGURES),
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
        report(
            f"paper/build/{SCALE}/alter-reproduction.pdf",
            caption="../report/paper.rst",
            category="Report",
        ),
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
    """Key success rates, one flat JSON per panel (what `dvc metrics show` and `dvc metrics diff` report;
    git tracks the folder) and all of them in one file for the HTML report."""
    input:
        **report_inputs("hardware", "runs", "base", "ceiling"),
    output:
        panels=directory(f"{RESULTS}/metrics"),
        summary=report(
            f"{RESULTS}/metrics.json",
            caption="../report/metrics.rst",
            category="Metrics",
        ),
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
        "alter dvc metrics --scale {params.scale} --hardware {input.hardware} --results {params.results}"
        " --runs {params.runs} --ceiling {input.ceiling} --out {output.panels}"
        " --summary {output.summary} > {log} 2>&1"
