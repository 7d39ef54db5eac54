"""The README's code blocks, and its "Your own objects" walk-through end to end.

Every fenced block of README.md is checked, as the HTML comment on the line before it says (docs/development.md):
``<!-- test: run -->`` runs it (Python with ``exec``, ``advae-hub`` lines in-process through ``main``); no marker
checks it without doing any work (Python compiles, bash passes ``bash -n``, every ``advae-hub`` line parses into
its config, every script and flag it names exists, YAML loads); ``<!-- test: skip -->`` leaves it alone. These
tests are offline and take seconds.

The walk-through (the CLI only, at tiny size): render a dataset file (and its held-out evaluation file),
fine-tune a zoo model on it (the zoo model is built from its recipe on a miss), and evaluate under the file's own
conditions.
"""

import json
import re
import shlex
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml

from advae_hub.cli import main, parse_config, split_command

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
EXAMPLE = REPO / "examples" / "novel-shapes"
MAX_README_LINES = 250
VENV_BIN = Path(sys.executable).parent


@dataclass(frozen=True)
class Block:
    lang: str
    code: str
    line: int  # of the opening fence, 1-based
    marker: str  # "run", "skip" or "check"


def readme_blocks(text: str) -> list[Block]:
    """The fenced code blocks of a Markdown text, each with the ``<!-- test: ... -->`` marker before it."""
    lines, blocks, i = text.splitlines(), [], 0
    while i < len(lines):
        m = re.match(r"^```(\S*)\s*$", lines[i])
        if not m:
            i += 1
            continue
        start, prev = i, next((ln.strip() for ln in reversed(lines[:i]) if ln.strip()), "")
        marker = re.match(r"<!--\s*test:\s*(\w+)", prev)
        i += 1
        while i < len(lines) and not lines[i].startswith("```"):
            i += 1
        blocks.append(Block(m[1], "\n".join(lines[start + 1 : i]) + "\n", start + 1, marker[1] if marker else "check"))
        i += 1
    return blocks


def shell_commands(code: str) -> list[list[str]]:
    """The commands of a bash block: continuation lines joined, comments dropped, split at ``&&`` / ``;``."""
    out = []
    for line in code.replace("\\\n", " ").splitlines():
        words = shlex.split(line, comments=True)
        cmd = []
        for w in words + ["&&"]:
            if w in ("&&", ";", "||"):
                if cmd:
                    out.append(cmd)
                cmd = []
            else:
                cmd.append(w)
    return out


def check_command(words: list[str], where: str) -> None:
    """A README command is what it claims to be, without doing its work."""
    exe, args = words[0], words[1:]
    if exe.endswith("advae-hub"):
        command, rest = split_command(args)  # ``study policy ...``: a command of two words
        assert command, f"{where}: unknown advae-hub command {args[:2]}"
        parse_config(command, rest)  # unknown fields and bad values raise
    elif exe == "bash":
        assert (REPO / args[0]).is_file(), f"{where}: no script {args[0]}"
    elif exe.endswith("python") and args and args[0].endswith(".py"):
        script = REPO / args[0]
        assert script.is_file(), f"{where}: no script {args[0]}"
        source = script.read_text()
        for flag in (a.partition("=")[0] for a in args[1:] if a.startswith("--")):
            assert f'"{flag}"' in source, f"{where}: {args[0]} defines no {flag}"
    elif exe.startswith(("lerobot-", ".venv/bin/")):
        name = Path(exe).name
        assert (VENV_BIN / name).exists(), f"{where}: {name} is not installed in the venv"
        if name.startswith("lerobot-"):
            assert any(a.startswith(("--policy.", "--env.")) for a in args), f"{where}: {name} names no policy or env"
    else:
        raise AssertionError(f"{where}: the README test does not know how to check {exe!r}; mark the block")


def test_readme_is_a_landing_page():
    text = README.read_text()
    assert len(text.splitlines()) <= MAX_README_LINES
    for cmd in ("bash scripts/reproduce.sh", "bash scripts/test.sh"):  # the two commands; .ci/run calls the second
        assert cmd in text
    for target in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", text):
        if "://" not in target:
            assert (REPO / target).exists(), f"README links to a missing {target}"


def test_readme_blocks_parse():
    """Every README block not marked ``run`` or ``skip`` is checked without running it."""
    blocks = [b for b in readme_blocks(README.read_text()) if b.marker == "check"]
    assert blocks
    for b in blocks:
        where = f"README.md:{b.line}"
        if b.lang == "python":
            compile(b.code, where, "exec")
        elif b.lang == "bash":
            r = subprocess.run(["bash", "-n"], input=b.code, text=True, capture_output=True)
            assert r.returncode == 0, f"{where}: {r.stderr}"
            for words in shell_commands(b.code):
                check_command(words, where)
        elif b.lang in ("yaml", "yml"):
            yaml.safe_load(b.code)
        else:
            assert b.lang in ("", "text"), f"{where}: no check for a {b.lang!r} block; mark it"


def test_readme_run_blocks_run(capsys):
    """The blocks marked ``<!-- test: run -->`` run as they are (they must be cheap)."""
    blocks = [b for b in readme_blocks(README.read_text()) if b.marker == "run"]
    assert blocks
    for b in blocks:
        where = f"README.md:{b.line}"
        if b.lang == "python":
            exec(compile(b.code, where, "exec"), {"__name__": "__readme__"})
        elif b.lang == "bash":
            for words in shell_commands(b.code):
                assert words[0].endswith("advae-hub"), f"{where}: only advae-hub lines run in-process"
                assert main(words[1:]) == 0, f"{where}: {shlex.join(words)}"
        else:
            raise AssertionError(f"{where}: cannot run a {b.lang!r} block")
    assert "advae-hub/tabletop-relations-mini@v1.0" in capsys.readouterr().out


def test_readme_block_markers_are_read():
    text = "x\n<!-- test: run -->\n```python\nprint(1)\n```\n\n```bash\nadvae-hub doctor  # hi\n```\n<!-- test: skip -->\n```text\nout\n```\n"
    assert [(b.lang, b.marker, b.line) for b in readme_blocks(text)] == [
        ("python", "run", 3),
        ("bash", "check", 7),
        ("text", "skip", 11),
    ]
    assert shell_commands("a --x 1 \\\n  --y 2  # c\nb && c d\n") == [["a", "--x", "1", "--y", "2"], ["b"], ["c", "d"]]
    with pytest.raises(AssertionError, match="does not know how to check"):
        check_command(["rm", "-rf", "x"], "t")
    with pytest.raises(AssertionError, match="defines no --no-such-flag"):
        check_command(["python", "scripts/policy_study.py", "--no-such-flag"], "t")


def _tiny_copy(src: Path, dest: Path, n_scenes: int) -> Path:
    text = src.read_text()
    lines = [
        f"n_scenes: {n_scenes}"
        if line.startswith("n_scenes:")
        else "chunk_size: 20"
        if line.startswith("chunk_size:")
        else line
        for line in text.splitlines()
    ]
    dest.write_text("\n".join(lines) + "\n")
    return dest


@pytest.mark.slow
def test_new_object_set_end_to_end_with_the_cli(tmp_path, mini, capsys):
    work = tmp_path / "novel"
    work.mkdir()
    shutil.copy(EXAMPLE / "torus.obj", work / "torus.obj")
    train_file = _tiny_copy(EXAMPLE / "dataset.yaml", work / "dataset.yaml", 40)
    eval_file = _tiny_copy(EXAMPLE / "eval.yaml", work / "eval.yaml", 60)
    root = tmp_path / "data"
    for f, name in ((train_file, "novel-shapes"), (eval_file, "novel-shapes-eval")):
        assert main(["render", str(f), "--root", str(root / name)]) == 0
        lock = json.loads(Path(f"{f}.lock.json").read_text())  # the first render pins the geometry
        assert lock["name"] == f"my-lab/{name}" and len(lock["checksum"]) == 64
    assert (
        main(["summary", str(train_file), "--root", str(root / "novel-shapes"), "--out", str(tmp_path / "summary")])
        == 0
    )
    capsys.readouterr()
    from advae_hub.models.zoo import installed_path

    shutil.rmtree(installed_path("test-advae-tiny"), ignore_errors=True)  # whatever an earlier test installed
    # test-advae-tiny is in no cache and the Hub is unreachable: --from takes the weights shipped with the package
    assert (
        main(
            [
                "finetune",
                "--from",
                "test-advae-tiny",
                "--dataset",
                str(train_file),
                "--root",
                str(root / "novel-shapes"),
                "--max-steps",
                "4",
                "--batch-size",
                "8",
                "--output-dir",
                str(tmp_path / "ft"),
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "building it" not in out
    tuned = json.loads((tmp_path / "ft" / "model" / "config.json").read_text())
    assert tuned["dataset"] == "my-lab/novel-shapes"
    assert (
        main(
            [
                "eval",
                "--models",
                "test-advae-tiny",
                f"tuned={tmp_path / 'ft' / 'model'}",
                "--dataset",
                str(eval_file),
                "--root",
                str(root / "novel-shapes-eval"),
                "--no-finetune",
                "--max-train-scenes",
                "30",
                "--max-test-scenes",
                "30",
                "--head.epochs=2",
                "--knn_train_per_type=40",
                "--probe_pairs=100",
                "--tsne_arrangements=10",
                "--output-dir",
                str(tmp_path / "eval"),
            ]
        )
        == 0
    )
    results = json.loads((tmp_path / "eval" / "results.json").read_text())
    # the file's own condition 1 beside condition 0; the paper's conditions name objects this catalog lacks
    assert sorted(results["splits"]) == ["0", "1"]
    assert results["splits"]["1"]["test_objects"] == "orange_torus, blue_cone"
    assert {"tuned/frozen", "test-advae-tiny/frozen", "displacement/frozen"} <= set(results["selection"])
    report = (tmp_path / "eval" / "report.md").read_text()
    assert "my-lab/novel-shapes-eval@v1.0" in report and "Too small for a reliable figure" in report
    # the fine-tuned encoder is refused on the scenes it was fine-tuned on
    assert (
        main(
            [
                "eval",
                "--models",
                f"tuned={tmp_path / 'ft' / 'model'}",
                "--dataset",
                str(train_file),
                "--root",
                str(root / "novel-shapes"),
                "--no-finetune",
            ]
        )
        == 2
    )
    assert "trained on my-lab/novel-shapes" in capsys.readouterr().err
