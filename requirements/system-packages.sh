#!/usr/bin/env bash
# Debian packages for headless MuJoCo rendering (EGL and OSMesa on Mesa's llvmpipe) and, with
# `--tex`, for building the LaTeX report. Installs the missing ones when run as root; otherwise
# prints the exact apt-get line and fails (for --tex: warns and goes on). Quiet and quick when nothing is missing.
set -euo pipefail

packages=(libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri libosmesa6)
optional=false
if [[ "${1:-}" == "--tex" ]]; then  # TeX is optional: without it the pipeline skips only the report
    packages=(latexmk texlive-latex-base texlive-latex-recommended texlive-fonts-recommended)
    optional=true
fi

missing=()
for package in "${packages[@]}"; do
    dpkg-query -W -f='${Status}' "$package" 2>/dev/null | grep -q "install ok installed" || missing+=("$package")
done
[[ ${#missing[@]} -eq 0 ]] && exit 0

line="apt-get install -y --no-install-recommends ${missing[*]}"
if [[ $(id -u) -ne 0 ]]; then
    echo "system packages missing: ${missing[*]}" >&2
    echo "run as root:  sudo apt-get update && sudo $line" >&2
    if $optional; then
        echo "(optional: without them the pipeline skips the LaTeX report)" >&2
        exit 0
    fi
    exit 1
fi
echo "installing system packages: ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
$line -qq >/dev/null
echo "system packages installed"
