"""``advae-hub study ...``: the studies' commands parse (the policy study's argparse-era flags included), and the
earlier entry points (``advae-hub reproduce``, ``advae_hub.reproduce``, ``scripts/policy_study.py``) still work."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from advae_hub.cli import COMMANDS, main, parse_config, split_command
from advae_hub.errors import ConfigError

REPO = Path(__file__).resolve().parents[2]


def _help(argv, capsys) -> str:
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 0
    return capsys.readouterr().out


def test_study_commands_print_their_help(capsys):
    text = _help(["study", "policy", "--help"], capsys)
    assert "usage: advae-hub study policy" in text
    assert all(f in text for f in ("--conditions", "--variants", "--hold_selection", "--executor", "--report_only"))
    text = _help(["study", "reproduce", "--help"], capsys)
    assert "usage: advae-hub study reproduce" in text and "--recipe" in text
    text = _help(["study", "--help"], capsys)  # the group lists its commands
    assert "reproduce" in text and "policy" in text
    with pytest.raises(SystemExit) as e:
        main(["study"])
    assert e.value.code == 2


def test_two_word_commands_split_off_their_arguments():
    assert split_command(["study", "policy", "--seeds", "0"]) == ("study policy", ["--seeds", "0"])
    assert split_command(["reproduce", "--recipe", "quick"]) == ("reproduce", ["--recipe", "quick"])
    assert split_command(["study", "nothing"])[0] is None and split_command([])[0] is None
    assert {"study reproduce", "study policy"} <= set(COMMANDS)


def test_policy_study_flags_give_its_config():
    from advae_hub.studies.policy_study import PolicyStudyConfig

    old = [
        "--conditions",
        "1",
        "--seeds",
        "0",
        "1",
        "--variants",
        "relation",
        "oracle",
        "pixels-resnet18-bn",
        "--encoder",
        "vae-tabletop",
        "--demos-version",
        "v1.3",
        "--batch-size",
        "4",
        "--max-steps",
        "3",
        "--no-hold-selection",
        "--act-images",
        "--layouts-from",
        "validation",
        "--out",
        "o",
        "--executor",
        "ray",
        "--address",
        "auto",
        "--report-only",
    ]
    want = PolicyStudyConfig(
        conditions=(1,),
        seeds=(0, 1),
        variants=("relation", "oracle", "pixels-resnet18-bn"),
        encoder="vae-tabletop",
        demos_version="v1.3",
        batch_size=4,
        max_steps=3,
        hold_selection=False,
        act_images=True,
        layouts_from="validation",
        out="o",
        executor="ray",
        address="auto",
        report_only=True,
    )
    assert parse_config("study policy", old) == want
    assert parse_config("study policy", []) == PolicyStudyConfig()
    default = PolicyStudyConfig()  # the README's study
    assert default.variants == ("relation", "relation-scenes", "oracle", "pixels") and default.hold_selection
    assert default.demo_set == "shapes" and default.head_scenes == 1500


def test_study_reproduce_is_reproduce():
    args = ["--recipe", "paper", "--output-dir", "o", "--workers", "2", "--seed_groups=true"]
    assert parse_config("study reproduce", args) == parse_config("reproduce", args)
    assert COMMANDS["study reproduce"].run is COMMANDS["reproduce"].run


@pytest.mark.parametrize(
    "args, message",
    [
        (["--variants", "relation", "nonesuch"], "unknown variants ['nonesuch']"),
        (["--conditions", "7"], "conditions of demo_set 'shapes' must be some of"),
        (["--pixels-backbone", "vgg"], "pixels_backbone must be one of"),
        (["--address", "auto"], "pass --executor ray"),
    ],
)
def test_bad_policy_study_settings_print_one_line(args, message, capsys):
    assert main(["study", "policy", *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("advae-hub study policy: error: ") and message in err and len(err.strip().splitlines()) == 1


def test_a_study_folder_refuses_other_settings(tmp_path):
    from advae_hub.studies.policy_study import STUDY_SETTINGS, _check_settings

    settings = dict.fromkeys(STUDY_SETTINGS) | {"steps": 6000}
    _check_settings(tmp_path, settings)  # the first run records them
    _check_settings(tmp_path, settings)  # the same settings resume
    with pytest.raises(ConfigError, match="other settings"):
        _check_settings(tmp_path, settings | {"steps": 3000})


def test_the_old_names_still_work():
    from advae_hub import reproduce as old
    from advae_hub.studies import reproduction

    assert old.reproduce is reproduction.reproduce and old.train_encoders is reproduction.train_encoders
    assert old.REPRODUCE_RECIPES is reproduction.REPRODUCE_RECIPES and old.VARIANTS is reproduction.VARIANTS
    assert old.QUICK_ARCHITECTURE == reproduction.QUICK_ARCHITECTURE


@pytest.mark.slow  # a subprocess that imports the whole stack
def test_the_policy_study_script_wraps_the_command():
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1"}
    r = subprocess.run(
        [sys.executable, "scripts/policy_study.py", "--help"],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
        cwd=REPO,
    )
    assert r.returncode == 0 and "usage: advae-hub study policy" in r.stdout and "--demos_version" in r.stdout, r.stderr
    r = subprocess.run(
        [sys.executable, "scripts/policy_study.py", "--variants", "nonesuch"],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
        cwd=REPO,
    )
    assert r.returncode == 2 and "unknown variants" in r.stderr
