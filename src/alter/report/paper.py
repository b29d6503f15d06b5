"""Build the LaTeX reproduction report (paper/alter-reproduction.tex) with latexmk."""

import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from alter.errors import AlterError
from alter.io import atomic_path

TEX_PACKAGES = "latexmk texlive-latex-base texlive-latex-recommended texlive-fonts-recommended"
INSTALL_HINT = f"install TeX: apt-get install --no-install-recommends {TEX_PACKAGES}"


def tex_available() -> bool:
    return shutil.which("latexmk") is not None and shutil.which("pdflatex") is not None


def build_report(source: Path, results: Path, scale: str, out: Path) -> Path:
    """Compile `source` against the tables and figures in `results`; write the PDF to `out` atomically."""
    if not tex_available():
        raise AlterError(f"latexmk/pdflatex not found; {INSTALL_HINT}")
    source, results = source.resolve(), results.resolve()
    with tempfile.TemporaryDirectory() as build:
        pretex = rf"\pdftrailerid{{}}\def\resultsdir{{{results}}}\def\scalename{{{scale}}}"
        command = ["latexmk", "-pdf", "-interaction=nonstopmode", "-halt-on-error", f"-outdir={build}",
                   f"-usepretex={pretex}", str(source)]  # fmt: skip
        done = subprocess.run(command, cwd=source.parent, capture_output=True, text=True,
                              env={**os.environ, "SOURCE_DATE_EPOCH": "0", "FORCE_SOURCE_DATE": "1"})  # fmt: skip
        pdf = Path(build) / source.with_suffix(".pdf").name
        if done.returncode != 0 or not pdf.exists():
            errors = [line for line in done.stdout.splitlines() if line.startswith("!")]
            raise AlterError(f"{source}: LaTeX failed: {errors[0] if errors else 'see the latexmk log'}")
        with atomic_path(out) as tmp:
            shutil.copyfile(pdf, tmp)
    return out
