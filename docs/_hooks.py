"""MkDocs hooks of the docs site (``hooks:`` in mkdocs.yml).

- ``reports/``, ``dataset_cards/`` and ``CHANGELOG.md`` live outside ``docs/`` (so that they read well on their
  own); they join the site as generated pages (with the figures and records they link) under ``reports/``,
  ``dataset_cards/`` and ``changelog.md``.
- Pages in ``docs/`` link to them as ``../reports/...`` (right when the Markdown is read in the repository);
  those links are rewritten to the pages' place in the site.
- ``<!-- cli-reference -->`` in a page is replaced by the CLI reference that ``advae_hub.cli_docs`` renders from
  the config dataclasses, so it cannot go stale.
"""

from __future__ import annotations

import re
from pathlib import Path

from mkdocs.structure.files import File

ROOT = Path(__file__).resolve().parents[1]
OUTSIDE = {"reports": "reports", "dataset_cards": "dataset_cards"}
MARKER = "<!-- cli-reference -->"


def on_files(files, config):
    for folder, uri in OUTSIDE.items():
        # the pages, and the figures and JSON records they link
        for path in sorted(p for p in (ROOT / folder).rglob("*") if p.suffix in (".md", ".png", ".json")):
            files.append(
                File.generated(config, f"{uri}/{path.relative_to(ROOT / folder).as_posix()}", abs_src_path=str(path))
            )
    files.append(File.generated(config, "changelog.md", abs_src_path=str(ROOT / "CHANGELOG.md")))
    return files


def on_page_markdown(markdown, page, config, files):
    if not page.file.generated_by:  # a page of docs/: its ../reports/ links point into the site's reports/
        markdown = re.sub(r"\]\(\.\./(reports|dataset_cards)/", r"](\1/", markdown)
        markdown = markdown.replace("](../CHANGELOG.md)", "](changelog.md)")
    if MARKER in markdown:
        from advae_hub.cli_docs import cli_reference_markdown

        markdown = markdown.replace(MARKER, cli_reference_markdown())
    return markdown
