"""After the smoke DAG: `snakemake --report` builds one self-contained HTML file that holds every
figure, table and the metrics, each with its caption (what `make report` writes)."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SNAKEMAKE = str(Path(sys.executable).with_name("snakemake"))
NAMES = ("hardware", "coordination", "retention", "head_size")

pytestmark = pytest.mark.skipif(
    not (ROOT / "results/smoke/metrics.json").exists(), reason="needs the smoke DAG's outputs (make smoke)"
)


@pytest.fixture(scope="module")
def report(tmp_path_factory) -> str:
    out = tmp_path_factory.mktemp("report") / "report.html"
    subprocess.run(
        [SNAKEMAKE, "--cores", "1", "--config", "scale=smoke", "--report", str(out)],
        cwd=ROOT, capture_output=True, text=True, check=True,
    )  # fmt: skip
    return out.read_text(encoding="utf-8")


def entry(report: str, path: str) -> str:
    """The report's JSON record of one result file (its name, caption, MIME type, rule...)."""
    match = re.search(re.escape(f'"{path}": {{') + r'(.*?)"job_properties"', report, re.S)
    assert match, f"{path} is not in the report"
    return match.group(1)


@pytest.mark.parametrize("name", NAMES)
def test_every_figure_and_table_is_in_the_report(report, name):
    figure = entry(report, f"results/smoke/figures/{name}.png")
    assert '"mime_type": "image/png"' in figure
    assert '"caption": "<p>' in figure  # the caption file was found and rendered
    table = entry(report, f"results/smoke/tables/{name}.csv")
    assert '"mime_type": "text/csv"' in table


@pytest.mark.parametrize("name", ["subgoals", "ceiling"])
def test_the_tables_without_a_figure_are_in_the_report(report, name):
    assert '"mime_type": "text/csv"' in entry(report, f"results/smoke/tables/{name}.csv")


def test_the_learning_curves_are_in_the_report(report):
    figure = entry(report, "results/smoke/figures/learning_curves.png")
    assert '"mime_type": "image/png"' in figure and '"caption": "<p>' in figure


def test_metrics_and_scale_are_in_the_report(report):
    assert '"mime_type": "application/json"' in entry(report, "results/smoke/metrics.json")
    assert "<strong>smoke</strong>" in report  # workflow/report/workflow.rst, rendered with the config
