#!/usr/bin/env bash
# The main job. Set up everything a fresh machine needs (idempotent), then reproduce the paper's evaluation on
# the embedded default, the quick recipe: render the datasets, train VAE, DVAE (= ADVAE's lambda=0 control),
# ADVAE, the invariant ADVAE and DVAE with another noise seed over 5 seeds (10 epochs each), evaluate, and write
# outputs/reproduce/eval/report.md. Rerunning resumes.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/advae-hub reproduce --recipe quick --output-dir outputs/reproduce "$@"
