#!/usr/bin/env bash
# Install lfsim, then run the main job on the bundled real volume (VTK's embryo scan):
# preprocess it into a brick store and print the store's summary. Output in demo_out/.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh
exec .venv/bin/python -m experiments.demo "$@"
