"""advae_hub.reproduce's trainings on an executor: Ray tasks save the same encoders as local processes."""

import pytest

from advae_hub import reproduce as rp
from advae_hub.eval.evaluate import EvalConfig

from .helpers import MINI

NARROW = {"hidden_dims": (8, 8, 16, 16, 16), "latent_dim": 16}


@pytest.mark.slow
def test_ray_trains_the_encoders_local_processes_train(ray_cluster, mini, tmp_path, monkeypatch):
    tiny = rp.ReproduceRecipe(
        "tiny-executors",
        "quick",
        1,
        1,
        MINI,
        EvalConfig(dataset=MINI, finetune=False),
        model_overrides=dict(NARROW),
        train_overrides={"max_steps": 2, "batch_size": 8},
        variants=("vae", "advae"),
    )
    monkeypatch.setitem(rp.REPRODUCE_RECIPES, tiny.name, tiny)
    local = rp.train_encoders(tiny.name, tmp_path / "local", progress=False, seed_groups=False, dataset=mini, workers=2)
    remote = rp.train_encoders(
        tiny.name, tmp_path / "ray", progress=False, seed_groups=False, dataset=mini, executor="ray"
    )
    assert list(local) == list(remote) == [("vae", 0), ("advae", 0)]
    for k in local:
        a, b = (local[k] / "model.safetensors").read_bytes(), (remote[k] / "model.safetensors").read_bytes()
        assert a == b, f"{k}: the Ray-trained weights differ from the local processes'"
    mtime = (remote["vae", 0] / "model.safetensors").stat().st_mtime_ns
    rp.train_encoders(tiny.name, tmp_path / "ray", progress=False, seed_groups=False, dataset=mini, executor="ray")
    assert (remote["vae", 0] / "model.safetensors").stat().st_mtime_ns == mtime  # finished encoders are kept


def test_reproduce_cli_takes_an_executor(capsys):
    from advae_hub.cli import main, parse_config

    cfg = parse_config("reproduce", ["--executor", "ray", "--address", "auto", "--workers", "4"])
    assert (cfg.executor, cfg.address, cfg.workers) == ("ray", "auto", 4)
    assert main(["reproduce", "--address", "auto"]) == 2
    assert "pass --executor ray" in capsys.readouterr().err
