"""The docs site builds with ``mkdocs build --strict`` (a broken link, a page missing from the nav that is linked,
or a generated page that fails is an error), the generated CLI reference covers every command and field with the
help text that ``--help`` prints, and the version is written in one place."""

import importlib.metadata
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
import yaml

import advae_hub
from advae_hub.cli import COMMANDS, main
from advae_hub.cli_docs import cli_reference_markdown, field_help, iter_fields

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.slow  # a full mkdocs build (CI runs it with the slow tier)
def test_docs_site_builds_strict(tmp_path):
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1", "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    r = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "-d", str(tmp_path / "site")],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    site = tmp_path / "site"
    cli = (site / "cli" / "index.html").read_text()
    assert "advae-hub train-policy" in cli and "--head.precision" in cli and "<!-- cli-reference -->" not in cli
    for page in (
        "reports/reproduction/index.html",
        "reports/policy-study/2026-12-15-v1.3/index.html",
        "dataset_cards/tabletop-relations-mini/index.html",
        "changelog/index.html",
        "api/index.html",
    ):
        assert (site / page).is_file(), page


def test_every_docs_page_is_in_the_nav():
    nav = yaml.safe_load((REPO / "mkdocs.yml").read_text())["nav"]
    listed = set(re.findall(r"'([\w./-]+\.md)'", str(nav)))
    pages = {p.relative_to(REPO / "docs").as_posix() for p in (REPO / "docs").rglob("*.md")}
    assert pages <= listed, pages - listed
    for folder in ("reports", "dataset_cards"):  # pages the hooks add from outside docs/
        for p in (REPO / folder).rglob("*.md"):
            assert f"{folder}/{p.relative_to(REPO / folder).as_posix()}" in listed, p


def test_cli_reference_covers_every_command_and_field():
    text = cli_reference_markdown()
    for name, cmd in COMMANDS.items():
        assert f"## `advae-hub {name}`" in text
        for f in iter_fields(cmd.config_class()):
            assert f"| `--{f.name}` |" in text, (name, f.name)
    train = {f.name: f for f in iter_fields(COMMANDS["train"].config_class())}
    assert train["lr"].help == "override the recipe." and train["max_steps"].type == "int | None"
    assert train["model"].default == "'advae'" and train["seed"].default == "0"
    evaluate = {f.name: f for f in iter_fields(COMMANDS["eval"].config_class())}
    assert evaluate["max_test_scenes"].help == evaluate["max_train_scenes"].help != ""  # ``a / b: text``
    assert evaluate["head"].default == "(group)" and evaluate["head.lr"].help
    render = {f.name: f for f in iter_fields(COMMANDS["render"].config_class())}
    assert render["name"].default == "required" and "independent job" in render["shard"].help


def _plain(text: str) -> str:
    return " ".join(text.replace("`", "").split())


@pytest.mark.parametrize("command", ["train", "eval", "render", "zoo", "reproduce"])
def test_field_help_is_what_help_prints(command, capsys):
    """The reference's help of a field is what ``advae-hub COMMAND --help`` prints for it (both come from the
    config docstrings; tests/test_cli_help.py checks every field of every command)."""
    with pytest.raises(SystemExit) as e:
        main([command, "--help"])
    assert e.value.code == 0
    printed = _plain(capsys.readouterr().out)
    helps = field_help(COMMANDS[command].config_class(), inherited=False)
    assert helps or command == "eval"
    for name, text in helps.items():
        assert _plain(text) in printed, (command, name)


def test_the_version_is_written_in_one_place():
    pyproject = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    assert "version" not in pyproject.get("dynamic", [])
    assert advae_hub.__version__ == importlib.metadata.version("advae-hub") == pyproject["version"]
    assert '__version__ = "' not in (REPO / "advae_hub" / "__init__.py").read_text()
    releases = re.findall(r"^## \[([^\]]+)\]", (REPO / "CHANGELOG.md").read_text(), re.M)
    assert releases[:2] == ["Unreleased", pyproject["version"]], releases
