"""The `advae-hub` command line: draccus configs, the legacy argparse spellings, config files, and which
errors print one line (exit 2) and which keep their traceback."""

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from advae_hub import cli
from advae_hub.cli import COMMANDS, main, parse_config
from advae_hub.errors import AdvaeHubError, ConfigError, UnknownNameError

from .helpers import MINI

REPO = Path(__file__).resolve().parents[1]
SMALL = "{hidden_dims: [8, 16, 16, 32, 32], latent_dim: 16}"


def _cli(*args, code=None):
    """Run the CLI (or ``code``) in a fresh interpreter that imports this checkout."""
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1"}
    cmd = [sys.executable, "-c", code] if code else [sys.executable, "-m", "advae_hub.cli", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env, cwd=REPO)


# --- draccus fields reach the configs -------------------------------------------------------------------


def test_train_fields_reach_the_trainer(tmp_path, mini):
    """`--lr`, `--precision`, `--model_overrides`... set from the command line drive an actual training run."""
    out = tmp_path / "run"
    rc = main(
        [
            "train",
            "--model=vae",
            f"--dataset={MINI}",
            "--lr=0.0123",
            "--precision=fp32",
            "--device=cpu",
            "--max_steps=1",
            "--batch_size=8",
            f"--model_overrides={SMALL}",
            f"--output_dir={out}",
            "--progress=false",
        ]
    )
    assert rc == 0
    ckpt = sorted((out / "checkpoints").iterdir())[-1]
    state = json.loads((ckpt / "state.json").read_text())
    assert state["counters"]["global_step"] == 1
    groups = json.loads(next(ckpt.glob("optimizers/gen/*param_groups*")).read_text())
    assert groups[0]["lr"] == pytest.approx(0.0123)  # the optimizer used it
    cfg = state["settings"]
    assert (cfg["model"], cfg["precision"], cfg["model_overrides"]["latent_dim"]) == ("vae", "fp32", 16)
    assert json.loads((out / "model" / "config.json").read_text())["latent_dim"] == 16


def test_nested_and_policy_fields_parse():
    ev = parse_config(
        "eval",
        [
            "--models=advae-tabletop",
            "--head.lr=0.02",
            "--head.epochs=7",
            "--finetune_fit.lr=5e-5",
            "--split_seed=3",
            "--relation=left",
        ],
    )
    assert (ev.head.lr, ev.head.epochs, ev.split_seed, ev.relation) == (0.02, 7, 3, "left")
    # a nested group given on the command line keeps its own defaults (3 epochs of 16 scenes), not FitConfig's
    assert (ev.finetune_fit.lr, ev.finetune_fit.epochs, ev.finetune_fit.batch_scenes) == (5e-5, 3, 16)
    assert type(ev.eval_config()).__name__ == "EvalConfig" and ev.eval_config().head == ev.head

    tp = parse_config(
        "train-policy",
        [
            "--policy.dim_model=64",
            "--policy.chunk_size=5",
            "--policy.n_action_steps=5",
            "--policy.freeze_encoder=false",
            "--lr_schedule=constant",
            "--num_workers=2",
        ],
    )
    assert (tp.policy.dim_model, tp.policy.chunk_size, tp.policy.freeze_encoder) == (64, 5, False)
    assert (tp.lr_schedule, tp.num_workers, tp.policy.type) == ("constant", 2, "advae_act")

    pe = parse_config("eval-policy", ["--policy=[a, b]", "--eval.relations=[top]", "--eval.n_videos=0"])
    assert [(c.split, c.relations, c.n_videos) for c in pe.run_configs()] == [
        ("seen", ("top",), 0),
        ("unseen", ("top",), 0),
    ]


def test_help_lists_the_fields(capsys):
    for command, fields in {
        "train": ("--lr", "--precision", "--device", "--model_overrides", "--noise_seed"),
        "eval": ("--head.lr", "--finetune_fit.epochs", "--models", "--config_path"),
        "train-policy": ("--policy.dim_model", "--policy.encoder", "--steps"),
    }.items():
        with pytest.raises(SystemExit) as e:
            main([command, "--help"])
        assert e.value.code == 0
        text = capsys.readouterr().out
        assert f"usage: advae-hub {command}" in text and all(f in text for f in fields), (command, text)


# --- the argparse CLI's spellings keep working ----------------------------------------------------------


def test_legacy_spellings_give_the_same_configs():
    from advae_hub.eval.evaluate import EvalRunConfig
    from advae_hub.policies.advae_act import ADVAEACTConfig
    from advae_hub.policies.evaluation import PolicyEvalConfig, PolicyEvalRunConfig
    from advae_hub.policies.training import TrainPolicyConfig
    from advae_hub.train.trainer import FinetuneConfig, TrainConfig

    same = {
        "render": (["NAME", "--root", "/r", "--shard", "1/4"], ["--name=NAME", "--root=/r", "--shard=1/4"]),
        "summary": ([], [f"--name={MINI}"]),
        "zoo": (["build", "advae-tabletop", "--seed", "2"], ["--action=build", "--name=advae-tabletop", "--seed=2"]),
        "fetch-robot": (["--force"], ["--force=true"]),
        "record": (
            ["advae-hub/tabletop-pick", "--version", "v1.1"],
            ["--name=advae-hub/tabletop-pick", "--version=v1.1"],
        ),
    }
    for command, (old, new) in same.items():
        assert parse_config(command, old) == parse_config(command, new), command
    # What the argparse CLI built from these arguments, field by field.
    assert parse_config(
        "train",
        [
            "--model",
            "vae",
            "--recipe",
            "paper",
            "--version",
            "v1.0",
            "--output-dir",
            "o",
            "--batch-size",
            "4",
            "--max-steps",
            "9",
            "--epochs",
            "2",
        ],
    ) == TrainConfig(
        model="vae", recipe="paper", dataset_version="v1.0", output_dir="o", batch_size=4, max_steps=9, epochs=2
    )
    assert parse_config("finetune", ["--from", "advae-tabletop"]) == FinetuneConfig(
        init_from="advae-tabletop", dataset="advae-hub/tabletop-relations-novel", output_dir="outputs/finetune"
    )
    assert (
        parse_config("finetune", ["--from", "advae-tabletop", "--episodes", "advae-hub/tabletop-undirected"]).episodes
        == "advae-hub/tabletop-undirected"
    )
    assert parse_config(
        "eval",
        [
            "--models",
            "advae=run0/model,run1/model",
            "vae-tabletop",
            "--no-finetune",
            "--conditions",
            "0",
            "2",
            "--head-seeds",
            "1",
            "2",
            "3",
            "--max-test-scenes",
            "50",
        ],
    ) == EvalRunConfig(
        models=("advae=run0/model,run1/model", "vae-tabletop"),
        finetune=False,
        conditions=(0, 2),
        head_seeds=(1, 2, 3),
        max_test_scenes=50,
    )
    assert parse_config(
        "eval-policy",
        [
            "--policy",
            "p1",
            "p2",
            "--condition",
            "1",
            "--split",
            "seen",
            "unseen",
            "--layouts",
            "16",
            "--videos",
            "2",
            "--max-steps",
            "40",
        ],
    ) == PolicyEvalRunConfig(
        policy=("p1", "p2"),
        split=("seen", "unseen"),
        eval=PolicyEvalConfig(condition=1, n_layouts=16, n_videos=2, max_steps=40),
    )
    assert parse_config("eval-policy", ["--policy=p1", "--split=seen"]).split == ("seen",)  # argparse took --opt=X too
    pixels = parse_config(
        "train-policy",
        [
            "--episodes",
            "advae-hub/tabletop-pick-c1",
            "--pixels-only",
            "--all-demos",
            "--steps",
            "30",
            "--batch-size",
            "16",
            "--output-dir",
            "outputs/policy-pixels",
        ],
    )
    assert pixels == TrainPolicyConfig(
        episodes="advae-hub/tabletop-pick-c1",
        steps=30,
        batch_size=16,
        output_dir="outputs/policy-pixels",
        successful_only=False,
        policy=ADVAEACTConfig(encoder=None, object_selection="none", act_sees_images=True),
    )
    ft = parse_config("train-policy", ["--encoder", "vae-tabletop", "--finetune-encoder", "--act-images"])
    assert (ft.policy.encoder, ft.policy.freeze_encoder, ft.policy.act_sees_images) == ("vae-tabletop", False, True)


def test_every_documented_command_line_parses():
    """The command lines of README.md, scripts/ and the dataset cards (placeholders filled in) still parse."""
    lines = """
        render advae-hub/tabletop-relations --root /shared/ds --shard 0/4
        merge advae-hub/tabletop-relations --root /shared/ds
        render advae-hub/tabletop-relations-mini --version v1.0
        summary advae-hub/tabletop-relations-mini --out outputs/summary
        train --model advae --recipe paper
        train --model advae --seeds 0 1 2 3 4 --output-dir outputs/advae-seeds
        reproduce --recipe paper --seed_groups=true
        finetune --from advae-tabletop --dataset advae-hub/tabletop-relations-novel
        zoo build advae-tabletop
        zoo push advae-tabletop
        zoo list
        record
        record advae-hub/tabletop-pick-c1
        train-policy --episodes advae-hub/tabletop-pick --encoder advae-tabletop --steps 3000 --batch-size 16
        train-policy --episodes advae-hub/tabletop-pick-c1 --encoder advae-tabletop --finetune-encoder --output-dir outputs/policy-ft
        eval-policy --policy outputs/policy outputs/policy-pixels --condition 1 --split seen unseen --layouts 16 --videos 2
        reproduce --recipe quick --output-dir outputs/reproduce
        eval --models advae-tabletop vae-tabletop dvae-tabletop --dataset advae-hub/tabletop-relations
        eval --models advae=run0/model,run1/model,run2/model vae=a,b --no-finetune --head-seeds 1 2 3
        eval --models advae-tabletop --attackers.fresh_hidden=512 --head.precision=fp32
        doctor
        datasets
    """
    for line in filter(None, map(str.split, lines.splitlines())):
        parse_config(line[0], line[1:])
    docs = [
        REPO / "README.md",
        *(REPO / "docs").glob("*.md"),
        *(REPO / "scripts").glob("*.sh"),
        *(REPO / "dataset_cards").glob("*.md"),
    ]
    readme = "".join(p.read_text() for p in docs)
    for line in filter(None, map(str.strip, lines.splitlines())):
        assert f"advae-hub {line}" in readme.replace(" vae=...", " vae=a,b"), (
            line
        )  # the list above is what the docs say


# --- config files ---------------------------------------------------------------------------------------


def test_config_path_loads_a_yaml_and_the_command_line_overrides_it(tmp_path):
    path = tmp_path / "eval.yaml"
    path.write_text(
        "models:\n  - advae=run0/model,run1/model\n  - vae-tabletop\nconditions: [1, 2]\nfinetune: false\n"
        "output_dir: outputs/e\nhead:\n  lr: 0.01\n  epochs: 9\nfinetune_fit:\n  lr: 0.0002\n"
    )
    cfg = parse_config("eval", [f"--config_path={path}", "--head.epochs=5", "--output-dir", "outputs/f"])
    assert cfg.models == ("advae=run0/model,run1/model", "vae-tabletop") and cfg.conditions == (1, 2)
    assert (cfg.finetune, cfg.head.lr, cfg.head.epochs, cfg.output_dir) == (False, 0.01, 5, "outputs/f")
    assert (cfg.finetune_fit.lr, cfg.finetune_fit.epochs) == (0.0002, 3)

    js = tmp_path / "train.json"
    js.write_text(json.dumps({"model": "dvae", "lr": 3e-4, "precision": "bf16", "model_overrides": {"latent_dim": 8}}))
    t = parse_config("train", ["--config_path", str(js), "--seed=4"])
    assert (t.model, t.lr, t.precision, t.model_overrides, t.seed) == ("dvae", 3e-4, "bf16", {"latent_dim": 8}, 4)

    bad = tmp_path / "bad.yaml"
    bad.write_text("lr: 0.1\nlearning_rate: 0.1\n")
    with pytest.raises(ConfigError, match="learning_rate"):
        parse_config("train", [f"--config_path={bad}"])
    with pytest.raises(ConfigError, match="no such file"):
        parse_config("train", [f"--config_path={tmp_path / 'missing.yaml'}"])


# --- errors ---------------------------------------------------------------------------------------------


@pytest.mark.slow  # many CLI runs
def test_user_errors_print_one_line_and_exit_2(tmp_path, capsys):
    cases = {
        ("train", "--precision=fp16"): "precision must be 'auto', 'fp32' or 'bf16'",
        ("train", "--lr=abc"): "Couldn't parse 'abc' into a float",
        ("train", "--recipe", "slow"): "unknown recipe 'slow'",
        ("eval", "--models", "x", "--transfer_adapt_epochs=-1"): "transfer_adapt_epochs must be >= 0",
        ("eval",): "eval needs models",
        ("zoo", "build"): "zoo build needs a NAME",
        ("train-policy", "--policy.n_action_steps=50"): "n_action_steps",  # LeRobot's own ACTConfig check
        ("summary", "advae-hub/no-such-set", "--root", str(tmp_path / "x")): "unknown dataset 'advae-hub/no-such-set'",
    }
    for args, message in cases.items():
        assert main(list(args)) == 2, args
        err = capsys.readouterr().err
        assert err.startswith(f"advae-hub {args[0]}: error: ") and message in err and err.count("\n") == 1, (args, err)
    # The same in a real process: exit status 2 and no traceback.
    r = _cli("summary", "advae-hub/no-such-set")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.splitlines()[-1].startswith("advae-hub summary: error: unknown dataset 'advae-hub/no-such-set'")


@pytest.mark.slow
def test_argparse_errors_exit_2_with_the_usage():
    r = _cli("render", "NAME", "--bogus", "1")
    assert (
        r.returncode == 2 and "usage: advae-hub render" in r.stderr and "unrecognized arguments: --bogus=1" in r.stderr
    )
    r = _cli("no-such-command")
    assert r.returncode == 2 and "invalid choice: 'no-such-command'" in r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.slow
def test_a_bug_keeps_its_traceback(monkeypatch):
    for exc in (RuntimeError, KeyError, ValueError):  # all three were once turned into one-line errors

        def broken(cfg, exc=exc):
            raise exc("an internal bug")

        monkeypatch.setitem(COMMANDS, "datasets", dataclasses.replace(COMMANDS["datasets"], run=broken))
        with pytest.raises(exc, match="an internal bug"):
            main(["datasets"])
    code = (
        "import dataclasses, sys\nfrom advae_hub import cli\n"
        "def broken(cfg):\n    raise RuntimeError('boom: an internal bug')\n"
        "cli.COMMANDS['datasets'] = dataclasses.replace(cli.COMMANDS['datasets'], run=broken)\n"
        "sys.exit(cli.main(['datasets']))\n"
    )
    r = _cli(code=code)
    assert r.returncode == 1 and "Traceback" in r.stderr and "RuntimeError: boom: an internal bug" in r.stderr


def test_user_error_classes_keep_their_builtin_types():
    from advae_hub.data.registry import get_dataset_entry
    from advae_hub.data.writer import DatasetIntegrityError
    from advae_hub.models._hub import PretrainedLoadError
    from advae_hub.robot.assets import RobotAssetsMissing
    from advae_hub.sim.device import RenderDeviceError

    for cls, base in (
        (DatasetIntegrityError, RuntimeError),
        (PretrainedLoadError, RuntimeError),
        (RenderDeviceError, RuntimeError),
        (RobotAssetsMissing, FileNotFoundError),
        (ConfigError, ValueError),
        (UnknownNameError, KeyError),
    ):
        assert issubclass(cls, AdvaeHubError) and issubclass(cls, base), cls
    with pytest.raises(KeyError) as e:
        get_dataset_entry("advae-hub/nope")
    assert isinstance(e.value, UnknownNameError) and str(e.value).startswith("unknown dataset 'advae-hub/nope'")


def test_a_missing_policy_directory_is_a_user_error(tmp_path):
    from advae_hub.models._hub import PretrainedLoadError
    from advae_hub.policies.training import load_policy

    with pytest.raises(PretrainedLoadError, match="not a policy directory"):
        load_policy(tmp_path / "no-policy")


def test_legacy_args_rewrites_only_the_old_spellings():
    ev = COMMANDS["eval"]
    assert cli.legacy_args(
        ["--models", "a=x,y", "b", "--no-finetune", "--head.lr=0.1", "--max-train-scenes", "-1"], ev
    ) == ['--models=["a=x,y", "b"]', "--finetune=false", "--head.lr=0.1", "--max_train_scenes=-1"]
    assert cli.legacy_args(["--models=[a, b]", "--finetune", "false"], ev) == ["--models=[a, b]", "--finetune=false"]
    assert cli.legacy_args(["--conditions", "[0, 2]", "--models=x"], ev) == ["--conditions=[0, 2]", '--models=["x"]']
    assert cli.legacy_args(["zoo-name", "--help"], COMMANDS["zoo"]) == ["--action=zoo-name", "--help"]


def test_probe_settings_reach_the_evaluation_config():
    cfg = parse_config("eval", ["--models", "advae-tabletop", "--attackers.fresh_hidden=512", "--head.precision=fp32"])
    assert cfg.attackers.fresh_hidden == 512 and cfg.attackers.mlp_hidden == 128 and cfg.head.precision == "fp32"
    assert parse_config("eval", ["--models", "advae-tabletop"]).head.precision == "auto"
