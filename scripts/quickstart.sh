#!/usr/bin/env bash
# Set up everything a fresh machine needs (idempotent), then run the main job on the embedded default:
# render (or load from cache) the mini dataset and print and plot its summary.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/advae-hub summary advae-hub/tabletop-relations-mini --out outputs/summary "$@"
