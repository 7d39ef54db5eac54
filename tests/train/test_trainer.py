import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file, save_file

from advae_hub import ADVAE, VAE
from advae_hub.train import trainer
from advae_hub.train.state import TrainingRun, TrainStateError
from advae_hub.train.trainer import TrainConfig, train
from advae_hub.utils.amp import choose_precision
from advae_hub.utils.hardware import cpu_kind

REPO = Path(__file__).resolve().parents[2]
SMALL = {"hidden_dims": [8, 16, 16, 32, 32], "latent_dim": 16}


def _cfg(out, **kw):
    base = dict(
        model="advae",
        recipe="quick",
        batch_size=8,
        epochs=2,
        seed=3,
        checkpoint_every=1,
        model_overrides=SMALL,
        output_dir=str(out),
        progress=False,
    )
    base.update(kw)
    return TrainConfig(**base)


def _torchrun(script: Path, code: str) -> None:
    """Run ``code`` in two CPU processes (gloo) with torch's own launcher, on a free port."""
    from ..helpers import free_port

    port = free_port()
    script.write_text(code)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--nproc-per-node",
            "2",
            "--master-port",
            str(port),
            str(script),
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert res.returncode == 0, res.stderr[-3000:]


def test_training_logs_losses_and_saves_a_hub_checkpoint(tmp_path, mini):
    final = train(_cfg(tmp_path / "run", max_steps=12), dataset=mini)
    hist = json.loads((tmp_path / "run" / "history.json").read_text())
    assert len(hist) == 12
    assert {"vae", "rec_objects", "rec_pair", "kld", "adv", "adv_gen", "blind", "gen"} <= set(hist[0])
    assert hist[-1]["vae"] < hist[0]["vae"]  # it learns
    for png in ("loss_curves.png", "reconstructions.png"):
        assert (tmp_path / "run" / png).stat().st_size > 1000
    m = ADVAE.from_pretrained(final)
    assert m.config.dataset == mini.name and m.config.recipe == "quick"
    assert m.config.metrics["final_vae"] > 0 and "train_samples_per_s" in m.config.metrics
    # the precision it trained in and the CPU kind that chose it (the quick recipe: auto)
    auto = choose_precision("auto")
    assert (m.config.metrics["train_precision"], m.config.metrics["train_precision_reason"]) == (auto.used, auto.reason)
    assert m.config.metrics["train_cpu_kind"] == cpu_kind().label
    # a rerun of the finished run (a zoo build rerun after its evaluation failed) resumes at max_steps and takes
    # no further step: the same history and the same weights
    weights = (final / "model.safetensors").read_bytes()
    again = train(_cfg(tmp_path / "run", max_steps=12), dataset=mini)
    assert len(json.loads((tmp_path / "run" / "history.json").read_text())) == 12
    assert (again / "model.safetensors").read_bytes() == weights


def _spy_on_start(monkeypatch) -> list:
    """Copies of the counters each TrainingRun.start resumed from (None: a fresh start); the trainer goes on
    updating the dict it got."""
    started, real = [], TrainingRun.start

    def start(self, *a, **k):
        counters = real(self, *a, **k)
        started.append(None if counters is None else dict(counters))
        return counters

    monkeypatch.setattr(TrainingRun, "start", start)
    return started


@pytest.mark.slow
def test_the_optimizers_step_every_tensor_at_once_and_give_the_per_tensor_loops_weights(tmp_path, mini, monkeypatch):
    """The trainer's Adam steps all tensors at once (``foreach``, fewer passes on a CPU) and trains the weights
    that the per-tensor loop, what CPUs get by default, trains: bit for bit, generator and adversary."""
    cfg = dict(max_steps=4, checkpoint_every=None)
    session = trainer.TrainingSession.setup([_cfg(tmp_path / "foreach", **cfg)], dataset=mini)
    assert {k: [g["foreach"] for g in o.param_groups] for k, o in session.optimizers.items()} == {
        "gen": [True],
        "adv": [True],
    }
    session.run()
    adam = torch.optim.Adam
    monkeypatch.setattr(torch.optim, "Adam", lambda params, **kw: adam(params, **{**kw, "foreach": False}))
    loop = trainer.TrainingSession.setup([_cfg(tmp_path / "loop", **cfg)], dataset=mini)
    loop.run()
    a, b = session.model.state_dict(), loop.model.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.slow
def test_exact_resume_after_kill_9(tmp_path, mini, monkeypatch):
    steps = 60
    ref = train(_cfg(tmp_path / "ref", max_steps=steps, epochs=10), dataset=mini)
    out = tmp_path / "killed"
    code = (
        "import sys; sys.path.insert(0, %r)\n"
        "from advae_hub.train.trainer import TrainConfig, train\n"
        "train(TrainConfig(model='advae', recipe='quick', batch_size=8, epochs=10, seed=3, checkpoint_every=1,"
        " model_overrides=%r, output_dir=%r, progress=False, max_steps=%d))\n"
    ) % (str(REPO), SMALL, str(out), steps)
    proc = subprocess.Popen([sys.executable, "-c", code], env=os.environ.copy(), stderr=subprocess.PIPE)
    run = TrainingRun(out, writer=False)
    deadline = time.time() + 300
    while time.time() < deadline:
        latest = run.latest()
        if latest is not None and int(latest.name.split("-")[1]) >= 5:
            break
        assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    latest = run.latest()
    killed_at = json.loads((latest / "state.json").read_text())["counters"]["global_step"]
    assert 5 <= killed_at < steps and latest.name == f"step-{killed_at:08d}"
    # Older checkpoints are removed once a newer one is in place (a kill can land between the two).
    assert len(list((out / "checkpoints").glob("step-*"))) in (1, 2)
    assert not (out / "model").exists()
    started = _spy_on_start(monkeypatch)
    resumed = train(_cfg(out, max_steps=steps, epochs=10), dataset=mini)
    assert started[0]["global_step"] == killed_at  # resumed, not retrained from scratch
    a, b = load_file(str(ref / "model.safetensors")), load_file(str(resumed / "model.safetensors"))
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    ha = json.loads((tmp_path / "ref" / "history.json").read_text())
    hb = json.loads((out / "history.json").read_text())
    assert ha == hb


def test_checkpoints_follow_the_step_and_time_rules(tmp_path, mini, monkeypatch):
    saved = []
    real = TrainingRun.save
    monkeypatch.setattr(
        TrainingRun, "save", lambda self, step, *a, **k: saved.append(step) or real(self, step, *a, **k)
    )
    train(_cfg(tmp_path / "time", max_steps=3, checkpoint_every=None, checkpoint_every_s=1e-9), dataset=mini)
    assert saved == [1, 2, 3]  # every step ends more than a nanosecond after the last checkpoint
    saved.clear()
    train(_cfg(tmp_path / "none", max_steps=3, checkpoint_every=None, checkpoint_every_s=None), dataset=mini)
    assert saved == [3]  # only the stop
    hist = [json.loads(line) for line in (tmp_path / "none" / "history.jsonl").read_text().splitlines()]
    assert hist == json.loads((tmp_path / "none" / "history.json").read_text()) and len(hist) == 3
    # A resumed run may change max_steps, not what its steps were computed from.
    with pytest.raises(TrainStateError, match="other settings.*lr: None -> 0.5"):
        train(_cfg(tmp_path / "none", max_steps=4, lr=0.5), dataset=mini)


def _save_legacy_checkpoint(path: Path, model, optimizers: dict, schedulers: dict, trainer_state: dict) -> None:
    """The checkpoint writer of advae_hub 0.1 (one directory, the history inside state.json), as it was."""
    import random

    import numpy as np

    path.mkdir(parents=True)
    save_file(
        {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}, str(path / "model.safetensors")
    )
    tensors, opt_meta = {}, {}
    for name, opt in optimizers.items():
        sd = opt.state_dict()
        state = {}
        for pid, st in sd["state"].items():
            entry = {}
            for k, v in st.items():
                tensors[f"{name}.{pid}.{k}"] = v.detach().cpu().contiguous()
                entry[k] = {"tensor": f"{name}.{pid}.{k}"}
            state[str(pid)] = entry
        opt_meta[name] = {"state": state, "param_groups": sd["param_groups"]}
    a, b, c = random.getstate()
    ns = np.random.get_state()
    meta = {
        "optimizers": opt_meta,
        "schedulers": {n: s.state_dict() for n, s in schedulers.items()},
        "trainer": trainer_state,
        "python_rng": [a, list(b), c],
        "numpy_rng": [ns[0], ns[1].tolist(), int(ns[2]), int(ns[3]), float(ns[4])],
    }
    save_file(tensors, str(path / "optim.safetensors"))
    save_file({"torch": torch.get_rng_state()}, str(path / "rng.safetensors"))
    (path / "state.json").write_text(json.dumps(meta))


@pytest.mark.slow
def test_a_checkpoint_of_the_earlier_layout_is_migrated_and_resumed_exactly(tmp_path, mini, monkeypatch):
    ref = train(_cfg(tmp_path / "ref", max_steps=9), dataset=mini)
    out = tmp_path / "old"
    real = TrainingRun.save

    def save_both(self, step, objects, counters=None):
        if step == 5:  # what advae_hub 0.1 would have left at step 5
            _save_legacy_checkpoint(
                out / "checkpoint",
                objects.modules["model"],
                objects.optimizers,
                objects.schedulers,
                {**counters, "history": self.history(), "config": {}},
            )
        return real(self, step, objects, counters)

    monkeypatch.setattr(TrainingRun, "save", save_both)
    train(_cfg(out, max_steps=5), dataset=mini)
    monkeypatch.setattr(TrainingRun, "save", real)
    for name in ("checkpoints", "history.jsonl", "history.json", "model"):
        shutil.rmtree(out / name) if (out / name).is_dir() else (out / name).unlink()
    started, real_migrate = [], trainer._migrate_legacy_checkpoint

    def migrate(*a):
        counters = real_migrate(*a)
        started.append(dict(counters))
        return counters

    monkeypatch.setattr(trainer, "_migrate_legacy_checkpoint", migrate)
    resumed = train(_cfg(out, max_steps=9), dataset=mini)
    assert started[0]["global_step"] == 5  # resumed from the migrated checkpoint, not retrained
    a, b = load_file(str(ref / "model.safetensors")), load_file(str(resumed / "model.safetensors"))
    assert all(torch.equal(a[k], b[k]) for k in a) and a.keys() == b.keys()
    assert json.loads((out / "history.json").read_text()) == json.loads((tmp_path / "ref" / "history.json").read_text())
    assert not (out / "checkpoint").exists() and TrainingRun(out).latest().name == "step-00000009"


@pytest.mark.slow
def test_two_process_data_parallel_gloo(tmp_path, mini):
    out = tmp_path / "ddp"
    code = (
        "import sys, os, hashlib; sys.path.insert(0, %r)\n"
        "import torch, torch.distributed as dist\n"
        "from advae_hub.train.trainer import TrainConfig, train\n"
        "train(TrainConfig(model='dvae', recipe='quick', batch_size=8, epochs=1, seed=1, checkpoint_every=100,"
        " model_overrides=%r, output_dir=%r, progress=False, max_steps=4))\n"
    ) % (str(REPO), SMALL, str(out))
    _torchrun(tmp_path / "ddp.py", code)
    hist = json.loads((out / "history.json").read_text())
    assert len(hist) == 4 and all(torch.isfinite(torch.tensor(h["vae"])) for h in hist)
    assert (out / "model" / "model.safetensors").exists()


@pytest.mark.slow
def test_gradient_sync_keeps_ranks_identical(tmp_path, mini):
    """Each rank sees a different half of every batch; averaged gradients keep their weights equal."""
    # run a few steps, then every rank writes the hash of its weights and of its last batch
    code = (
        "import sys, os, hashlib; sys.path.insert(0, %r)\n"
        "import torch, torch.distributed as dist\n"
        "from advae_hub.train import trainer\n"
        "dist.init_process_group('gloo')\n"
        "captured = {}\n"
        "real_step = trainer._gen_step\n"
        "def step(model, batch, opts, world, *rest, **kw):\n"
        "    out = real_step(model, batch, opts, world, *rest, **kw)\n"
        "    captured['h'] = hashlib.sha256(b''.join(p.detach().contiguous().numpy().tobytes() for p in model.generator_parameters())).hexdigest()\n"
        "    captured['b'] = hashlib.sha256(batch[2].numpy().tobytes()).hexdigest()\n"
        "    return out\n"
        "trainer._gen_step = step\n"
        "trainer.train(trainer.TrainConfig(model='vae', recipe='quick', batch_size=8, epochs=1, seed=2, checkpoint_every=100,"
        " model_overrides=%r, output_dir=%r, progress=False, max_steps=3))\n"
        "open(os.path.join(%r, 'rank%%d.txt' %% dist.get_rank()), 'w').write(captured['h'] + ' ' + captured['b'])\n"
    ) % (str(REPO), SMALL, str(tmp_path / "run"), str(tmp_path))
    _torchrun(tmp_path / "sync.py", code)
    w0, b0 = (tmp_path / "rank0.txt").read_text().split()
    w1, b1 = (tmp_path / "rank1.txt").read_text().split()
    assert b0 != b1  # different data on each rank
    assert w0 == w1  # identical weights


@pytest.mark.slow
def test_finetune_and_random_init_zoo_entry(tmp_path, mini):
    from advae_hub.train.zoo import build_zoo_model

    base = train(_cfg(tmp_path / "base", model="vae", max_steps=3), dataset=mini)
    tuned = train(_cfg(tmp_path / "tuned", model="vae", max_steps=3, init_from=str(base)), dataset=mini)
    a, b = VAE.from_pretrained(base), VAE.from_pretrained(tuned)
    assert a.config.hidden_dims == b.config.hidden_dims
    assert not torch.equal(a.pair_encoder.fc_mu.weight, b.pair_encoder.fc_mu.weight)
    path = build_zoo_model("random-init", progress=False)
    m = ADVAE.from_pretrained("random-init")
    bn = m.pair_encoder.features[1]
    assert int(bn.num_batches_tracked) > 0 and not torch.allclose(bn.running_mean, torch.zeros_like(bn.running_mean))
    assert path.name == "random-init"
