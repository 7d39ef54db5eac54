#!/usr/bin/env bash
# The main job. Set up everything a fresh machine needs (idempotent), then reproduce the paper's evaluation on
# the embedded default, the quick recipe: render both datasets, train VAE, DVAE, ADVAE and the ADVAE lambda=0
# ablation over 3 seeds, evaluate, and write outputs/reproduce/eval/report.md. Rerunning resumes.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/advae-hub reproduce --recipe quick --output-dir outputs/reproduce "$@"
