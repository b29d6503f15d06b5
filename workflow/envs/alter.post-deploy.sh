#!/usr/bin/env bash
# Runs once inside the freshly created conda environment, from the repository root.
set -euo pipefail
python requirements/install.py
python -m pip install -q --no-deps --no-build-isolation -e .
