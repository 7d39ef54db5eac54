"""The policy study: ``advae-hub study policy`` (``advae_hub.studies.policy_study``), with the same flags.

.venv/bin/python scripts/policy_study.py --conditions 1 2 --seeds 0 1 2 --demos-version v1.3   # the defaults
.venv/bin/python scripts/policy_study.py --help                                                # every flag
"""

import sys

from advae_hub.cli import main

if __name__ == "__main__":
    sys.exit(main(["study", "policy", *sys.argv[1:]]))
