"""Print (or write) the `advae-hub` CLI reference that docs/cli.md shows, generated from the config dataclasses.

    .venv/bin/python scripts/gen_cli_docs.py [--out FILE]

The docs site inserts the same text at build time (docs/_hooks.py); this script is for reading it without
building the site, or for diffing it after a config change.
"""

import argparse
from pathlib import Path

from advae_hub.cli_docs import cli_reference_markdown


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", help="write the Markdown here instead of printing it")
    args = p.parse_args()
    text = cli_reference_markdown()
    if args.out:
        Path(args.out).write_text(text)
    else:
        print(text)


if __name__ == "__main__":
    main()
