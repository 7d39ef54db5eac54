"""``advae-hub COMMAND --help`` describes every field with its config docstring's entry (the text the docs' CLI
reference shows), and prints each option and each line once."""

import re

import pytest

from advae_hub.cli import COMMANDS, main
from advae_hub.cli_docs import iter_fields

_OPTION = re.compile(r"^  (--[\w.]+)((?: \S+)*)(?: {2,}(.*))?$")  # ``  --head.lr float    head learning rate.``


def _plain(text: str) -> str:
    return " ".join(text.replace("`", "").split())


def _help(command: str, capsys, monkeypatch) -> str:
    monkeypatch.setenv("COLUMNS", "100")
    with pytest.raises(SystemExit) as e:
        main([command, "--help"])
    assert e.value.code == 0
    return capsys.readouterr().out


def _options(text: str) -> list[tuple[str, str]]:
    """``(--option, its description)`` for every option ``--help`` lists, in order (usage lines skipped)."""
    out: list[list[str]] = []
    for line in text.splitlines():
        m = _OPTION.match(line)
        if m:
            out.append([m[1], m[3] or ""])
        elif out and line.startswith(" " * 8):
            out[-1][1] += " " + line.strip()  # a description that wraps, or that starts under a long option
        elif not line.strip() or not line.startswith(" " * 8):
            out.append(["", ""])  # a blank line or a group title ends the description
    return [(o, _plain(d)) for o, d in out if o]


@pytest.mark.parametrize("command", [c for c in COMMANDS if c not in ("doctor", "datasets")])
def test_every_field_has_its_docstring_help(command, capsys, monkeypatch):
    text = _help(command, capsys, monkeypatch)
    options = _options(text)
    described = dict(options)
    assert len(described) == len(options), [o for o, _ in options if [p for p, _ in options].count(o) > 1]
    fields = list(iter_fields(COMMANDS[command].config_class()))
    assert fields
    first_of: dict[str, str] = {}
    for f in fields:
        assert f.help, f"{command} --{f.name}: no `Attributes:` entry in its config's docstring"
        shown = described[f"--{f.name}"]
        assert shown and shown != "(default: None)", (command, f.name)
        first = first_of.setdefault(_plain(f.help), f.name)
        # a shared entry (``a / b: text``, a group extending another's class) is printed once, at its first field
        assert _plain(f.help) in shown if first == f.name else shown.startswith(f"see --{first}."), (
            command,
            f.name,
            shown,
        )
    # nothing twice: each option line once (draccus registers ``--head`` twice), each field's text once
    lines = [line.strip() for line in text.split("options:", 1)[1].splitlines() if line.strip().startswith("--")]
    texts = [re.sub(r" \(default: .*\)$", "", d) for _, d in options]
    texts = [t for t in texts if t and not t.startswith("see --")]
    for printed in (lines, texts):
        assert len(printed) == len(set(printed)), sorted({t for t in printed if printed.count(t) > 1})


def test_help_texts_come_from_the_docstrings(capsys, monkeypatch):
    """A few entries written out, against draccus's own help (empty, or the source after the field)."""
    finetune = dict(_options(_help("finetune", capsys, monkeypatch)))
    assert finetune["--progress"] == "show progress bars. (default: True)"
    assert finetune["--model"].startswith("vae, dvae or advae.")
    assert finetune["--batch_size"] == "see --epochs. (default: None)"  # ``epochs / batch_size / lr: ...``
    evaluate = dict(_options(_help("eval", capsys, monkeypatch)))
    assert evaluate["--head.lr"] == "head learning rate. (default: 0.001)"
    assert evaluate["--finetune_fit.lr"].startswith("see --head.lr. (default: ")
    assert evaluate["--head"].endswith("A YAML or JSON file of the whole group. (default: None)")
    policy = dict(_options(_help("train-policy", capsys, monkeypatch)))
    assert policy["--steps"].startswith("optimiser steps in all")
    assert policy["--policy.pixels_backbone"].startswith("ACT's image stream: resnet18")
