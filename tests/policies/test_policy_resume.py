"""`advae-hub train-policy` resumes after kill -9 and ends with the weights of an uninterrupted run."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from advae_hub.cli import main
from advae_hub.models import ADVAE
from advae_hub.train.state import TrainingRun

# training and rolling out policies (a recorded demo set, ACT steps): the slow tier
pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]
NARROW = {"hidden_dims": (8, 8, 16, 16, 16), "latent_dim": 16}
STEPS, EVERY, BATCH, KILL_AFTER = 40, 4, 16, 24  # ~18 batches an epoch: the kill lands in the second


@pytest.fixture
def cli_cache(pick_mini, tmp_path, monkeypatch):
    """An advae_hub cache in which the CLI finds the session's recorded pick-mini episodes."""
    cache = tmp_path / "cache"
    link = cache / "datasets" / pick_mini.recipe.name / pick_mini.recipe.version
    link.parent.mkdir(parents=True)
    link.symlink_to(pick_mini.root, target_is_directory=True)
    monkeypatch.setenv("ADVAE_HUB_CACHE", str(cache))
    return cache


def _args(encoder, out, steps=STEPS):
    return [
        "train-policy",
        "--episodes",
        "advae-hub/tabletop-pick-mini",
        "--encoder",
        str(encoder),
        "--steps",
        str(steps),
        "--batch-size",
        str(BATCH),
        "--seed",
        "1",
        "--checkpoint-every",
        str(EVERY),
        "--output-dir",
        str(out),
    ]


def _step(path: Path) -> int:
    return int(path.name.split("-")[1])


def test_policy_training_resumes_exactly_after_kill_9(cli_cache, tmp_path, capsys, monkeypatch):
    torch.manual_seed(0)
    encoder = ADVAE(**NARROW).eval().save_pretrained(tmp_path / "encoder")
    ref = tmp_path / "ref"
    assert main(_args(encoder, ref)) == 0
    assert not (tmp_path / "ref-training").exists()  # checkpoints go once the policy is saved

    out = tmp_path / "killed"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen(
        [sys.executable, "-m", "advae_hub.cli", *_args(encoder, out)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    run = TrainingRun(tmp_path / "killed-training", writer=False)
    deadline = time.time() + 120
    while time.time() < deadline:
        latest = run.latest()
        if latest is not None and _step(latest) >= KILL_AFTER:
            break
        assert proc.poll() is None, proc.stderr.read().decode()[-3000:]
        time.sleep(0.01)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    killed_at = _step(run.latest())
    assert KILL_AFTER <= killed_at < STEPS and killed_at % EVERY == 0
    assert not out.exists()  # no policy directory from a killed run
    logged = len(run.history())
    assert logged >= killed_at  # lines past the checkpoint may be there: resuming must drop them

    # Other settings are refused rather than continued from this checkpoint.
    capsys.readouterr()
    assert main(_args(encoder, out, steps=STEPS + 1)) == 2
    err = capsys.readouterr().err
    assert "other settings" in err and f"steps: {STEPS} -> {STEPS + 1}" in err
    assert _step(run.latest()) == killed_at

    started, real_start = [], TrainingRun.start
    monkeypatch.setattr(
        TrainingRun, "start", lambda self, *a, **k: started.append(real_start(self, *a, **k)) or started[-1]
    )
    assert main(_args(encoder, out)) == 0
    assert started[0]["step"] == killed_at  # resumed, not retrained from scratch
    a, b = load_file(str(ref / "model.safetensors")), load_file(str(out / "model.safetensors"))
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    ha = json.loads((ref / "train_history.json").read_text())
    assert ha["frames"] // BATCH < killed_at  # resumed after the first epoch: the data order of a later one
    hb = json.loads((out / "train_history.json").read_text())
    assert [h["step"] for h in hb["history"]] == list(range(STEPS))
    assert ha["history"] == hb["history"] and ha["episodes"] == hb["episodes"]
    assert not (tmp_path / "killed-training").exists()


def test_cli_passes_resume_and_checkpoint_interval(monkeypatch):
    import advae_hub.policies.training as training
    import advae_hub.robot.episodes as episodes

    calls = []
    monkeypatch.setattr(episodes, "load_episodes", lambda name, *a, **k: name)
    monkeypatch.setattr(training, "train_policy", lambda ep, cfg, out, **kw: calls.append((ep, out, kw)) or Path(out))
    base = ["train-policy", "--episodes", "advae-hub/tabletop-pick-mini", "--output-dir", "o"]
    assert main(base) == 0
    assert main([*base, "--no-resume", "--checkpoint-every", "7"]) == 0
    assert [(c[2]["resume"], c[2]["checkpoint_every"]) for c in calls] == [(True, 500), (False, 7)]
    assert calls[0][:2] == ("advae-hub/tabletop-pick-mini", "o")
