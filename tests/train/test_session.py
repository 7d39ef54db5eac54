"""The public training-step API: a loop driven by hand trains what train_group trains."""

import json

import pytest
import torch
from safetensors.torch import load_file

from advae_hub.train.state import TrainingRun
from advae_hub.train.trainer import TrainConfig, TrainingSession, TrainingSessionError, train_group

SMALL = {"hidden_dims": [8, 16, 16, 32, 32], "latent_dim": 16}


def _cfg(out, **kw):
    base = dict(
        model="advae",
        recipe="quick",
        batch_size=8,
        epochs=2,
        seed=3,
        checkpoint_every=None,
        checkpoint_every_s=None,
        model_overrides=SMALL,
        output_dir=str(out),
        progress=False,
    )
    return TrainConfig(**{**base, **kw})


def test_steps_by_hand_equal_train_group(tmp_path, mini):
    n = 3
    (ref,) = train_group([_cfg(tmp_path / "ref", max_steps=n)], dataset=mini)
    session = TrainingSession.setup([_cfg(tmp_path / "hand", max_steps=n)], dataset=mini)
    assert not session.done and session.global_step == 0
    losses = []
    while not session.done:
        losses.append(session.step())
    assert len(losses) == n and session.global_step == n
    with pytest.raises(TrainingSessionError, match=f"done at step {n}.*max_steps {n}"):
        session.step()
    (final,) = session.save()
    a, b = load_file(str(ref / "model.safetensors")), load_file(str(final / "model.safetensors"))
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    hist = json.loads((tmp_path / "hand" / "history.json").read_text())
    assert hist == json.loads((tmp_path / "ref" / "history.json").read_text())
    assert [{k: v for k, v in h.items() if k not in ("step", "epoch")} for h in hist] == losses
    with pytest.raises(TrainingSessionError, match="saved"):
        session.step()


def test_a_group_stopped_early_saves_a_resumable_checkpoint(tmp_path, mini):
    cfgs = [_cfg(tmp_path / f"seed-{s}", seed=s, model="dvae") for s in (0, 1)]
    session = TrainingSession.setup(cfgs, dataset=mini, group_dir=tmp_path)
    with pytest.raises(TrainingSessionError, match="no step"):
        session.save()
    losses = [session.step() for _ in range(2)]
    assert len(losses[0]["vae"]) == 2  # one value per seed
    assert not session.done  # the schedule has two epochs: stopped early, by hand
    finals = session.save()
    assert finals == [tmp_path / "seed-0" / "model", tmp_path / "seed-1" / "model"]
    assert all((f / "model.safetensors").exists() for f in finals)
    assert TrainingRun(tmp_path).latest().name == "step-00000002"  # the run resumes from its last step
    with pytest.raises(TrainingSessionError, match="saved"):
        session.save()
