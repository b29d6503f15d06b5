"""Build the LaTeX reproduction report (paper/alter-reproduction.tex) with latexmk."""

import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

from alter.errors import AlterError
from alter.io import atomic_path

TEX_PACKAGES = "latexmk texlive-latex-base texlive-latex-recommended texlive-fonts-recommended"
INSTALL_HINT = f"install TeX: apt-get install --no-install-recommends {TEX_PACKAGES}"

# What each scale is for, boxed on the report's first page after "built at the SCALE scale, which"
# (LaTeX text). The paper scale gets no box; a scale read from a YAML file gets OTHER_SCALE_NOTICE.
SCALE_NOTICES = {
    "smoke": "checks in CI that every stage runs, on tiny settings. Its numbers say nothing about the method.",
    "default": "is the two-hour CPU reproduction: a smaller model reading the simulator's state instead of "
    "cameras, fewer single-arm demonstrations and smaller evaluation panels than the paper's (see "
    r"\texttt{docs/departures.md}). Its numbers are not the paper's experiment.",
    "paper-tiny": "runs the paper's architecture and camera observations with tiny steps, demonstration "
    "counts and panels, as a plumbing check. Its numbers say nothing about the method.",
}
OTHER_SCALE_NOTICE = (
    "was read from a scale file. It is not the paper's scale: its numbers are not the paper's experiment."
)


def tex_available() -> bool:
    return shutil.which("latexmk") is not None and shutil.which("pdflatex") is not None


def scale_title(scale: str) -> str:
    """The scale's name as the report prints it: a scale YAML file by its stem, never by its path."""
    return Path(scale).stem if scale.endswith((".yaml", ".yml")) or "/" in scale else scale


def display_path(path: Path, root: Path | None = None) -> str:
    """`path` as the report prints it: relative to `root` (default: the working directory, the
    repository root where the pipeline runs) when it lies inside, else its last folder's name alone,
    so that no machine's absolute path reaches the PDF."""
    root = (root or Path.cwd()).resolve()
    resolved = path.resolve()
    if resolved.is_relative_to(root):
        return resolved.relative_to(root).as_posix()
    return resolved.name


_TEX_SPECIALS = {"\\": r"\textbackslash{}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}"}


def _tex_text(text: str) -> str:
    """Plain text as LaTeX text (the characters a path or scale name may carry)."""
    return re.sub(r"[\\&%$#_{}~^]", lambda m: _TEX_SPECIALS.get(m[0], "\\" + m[0]), text)


def report_definitions(results: Path, scale: str, root: Path | None = None) -> str:
    r"""The macros the report's source reads, as LaTeX: \resultsdir (where latexmk finds the tables and
    figures; never printed), \resultsname (the same folder as `display_path` prints it), \scalename, and,
    for every scale but `paper`, \scalenotice (SCALE_NOTICES)."""
    name = scale_title(scale)
    lines = [
        rf"\def\resultsdir{{{results.resolve().as_posix()}}}",
        rf"\def\resultsname{{{_tex_text(display_path(results, root))}}}",
        rf"\def\scalename{{{_tex_text(name)}}}",
    ]
    if name != "paper":
        lines.append(rf"\def\scalenotice{{{SCALE_NOTICES.get(scale, OTHER_SCALE_NOTICE)}}}")
    return "\n".join(lines) + "\n"


def build_report(source: Path, results: Path, scale: str, out: Path) -> Path:
    """Compile `source` against the tables and figures in `results`; write the PDF to `out` atomically."""
    if not tex_available():
        raise AlterError(f"latexmk/pdflatex not found; {INSTALL_HINT}")
    source = source.resolve()
    with tempfile.TemporaryDirectory() as build:
        definitions = Path(build) / "report-definitions.tex"
        definitions.write_text(report_definitions(results, scale))
        # no trailer ID and no /PTEX.FileName (the included figures' absolute paths) in the PDF
        pretex = rf"\pdftrailerid{{}}\pdfsuppressptexinfo=-1\input{{{definitions.as_posix()}}}"
        # (the job keeps the source's name: TeX would otherwise name it after the first file it reads)
        command = ["latexmk", "-pdf", "-interaction=nonstopmode", "-halt-on-error", f"-outdir={build}",
                   f"-jobname={source.stem}", f"-usepretex={pretex}", str(source)]  # fmt: skip
        done = subprocess.run(command, cwd=source.parent, capture_output=True, text=True,
                              env={**os.environ, "SOURCE_DATE_EPOCH": "0", "FORCE_SOURCE_DATE": "1"})  # fmt: skip
        pdf = Path(build) / source.with_suffix(".pdf").name
        if done.returncode != 0 or not pdf.exists():
            errors = [line for line in done.stdout.splitlines() if line.startswith("!")]
            raise AlterError(f"{source}: LaTeX failed: {errors[0] if errors else 'see the latexmk log'}")
        with atomic_path(out) as tmp:
            shutil.copyfile(pdf, tmp)
    return out
