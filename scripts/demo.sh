#!/usr/bin/env bash
# Install lfsim, then run the main job on the bundled real volume (VTK's embryo scan):
# brick store -> light field of the 72-projector display -> what observers across the viewing zone
# see, against the ideal view. Pictures and a summary in demo_out/.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh
exec .venv/bin/python -m experiments.demo "$@"
