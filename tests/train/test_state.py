"""The resumable training-state layer: checkpoints, RNG, JSONL history, schedule, sampler, atomic writes."""

import json
import os
import random
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from advae_hub.train.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from advae_hub.train.state import CheckpointSchedule, ShuffledBatches, TrainingRun, TrainObjects, TrainStateError
from advae_hub.utils.io import atomic_dir_write, atomic_write_text

REPO = Path(__file__).resolve().parents[2]


def _objects(seed: int = 0, channels_last: bool = True) -> TrainObjects:
    torch.manual_seed(seed)
    model = torch.nn.Sequential(
        torch.nn.Conv2d(3, 4, 3),
        torch.nn.BatchNorm2d(4),
        torch.nn.Dropout(0.3),
        torch.nn.Flatten(),
        torch.nn.Linear(4 * 4 * 4, 2),
    )
    if channels_last:
        model = model.to(memory_format=torch.channels_last)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-2, weight_decay=0.1)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda k: 0.9**k)
    sampler = ShuffledBatches(10, 3, torch.Generator().manual_seed(seed))
    return TrainObjects(
        modules={"model": model}, optimizers={"opt": opt}, schedulers={"lr": sched}, stateful={"sampler": sampler}
    )


def _train(
    objs: TrainObjects,
    steps: int,
    data: torch.Tensor,
    run: TrainingRun | None = None,
    start: int = 0,
    save_at: int | None = None,
) -> int:
    """Steps that draw from every global generator (dropout, random, numpy) and the sampler."""
    model, opt, sched = objs.modules["model"], objs.optimizers["opt"], objs.schedulers["lr"]
    sampler = objs.stateful["sampler"]
    step = start
    while step < steps:
        for idx in sampler:
            noise = random.gauss(0, 1) + float(np.random.normal())
            loss = model(data[idx]).pow(2).mean() * (1 + 0.01 * noise)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            sampler.advance()
            if run is not None:
                run.log({"step": step, "loss": loss.item()})
            step += 1
            if step == save_at:
                run.save(step, objs, {"note": "mid-epoch"})
                return step
            if step >= steps:
                return step
    return step


def test_resume_restores_weights_optimizer_schedule_sampler_and_rng_exactly(tmp_path):
    data = torch.randn(10, 3, 6, 6)
    random.seed(1), np.random.seed(1)
    ref = _objects()
    _train(ref, 11, data)
    ref_next = (random.random(), np.random.random(), torch.rand(3))

    random.seed(1), np.random.seed(1)
    run = TrainingRun(tmp_path / "run")
    first = _objects()
    assert run.start(first, {"lr": 1e-2}) is None
    assert _train(first, 11, data, run, save_at=5) == 5  # mid-epoch (3 batches an epoch)
    for _ in range(7):  # whatever happens after the checkpoint is forgotten
        random.random(), np.random.normal(), torch.rand(1)

    again = TrainingRun(tmp_path / "run")
    second = _objects(seed=99)  # other initial weights and sampler seed: all must come from the checkpoint
    counters = again.start(second, {"lr": 1e-2})
    assert counters == {"note": "mid-epoch", "step": 5}
    _train(second, 11, data, again, start=5)
    for k, v in ref.modules["model"].state_dict().items():
        assert torch.equal(v, second.modules["model"].state_dict()[k]), k
    a, b = ref.optimizers["opt"].state_dict(), second.optimizers["opt"].state_dict()
    assert a["param_groups"] == b["param_groups"]
    for pid in a["state"]:
        for k in a["state"][pid]:
            assert torch.equal(a["state"][pid][k], b["state"][pid][k])
    assert ref.schedulers["lr"].state_dict() == second.schedulers["lr"].state_dict()
    got_next = (random.random(), np.random.random(), torch.rand(3))
    assert got_next[:2] == ref_next[:2] and torch.equal(got_next[2], ref_next[2])  # the global generators
    assert [h["step"] for h in again.history()] == list(range(11))


def test_rng_round_trip_keeps_cached_gaussians(tmp_path):
    random.seed(3), np.random.seed(3), torch.manual_seed(3)
    random.gauss(0, 1), np.random.normal()  # both generators now hold a cached second Gaussian
    objs = TrainObjects(modules={"m": torch.nn.Linear(2, 2)})
    save_checkpoint(tmp_path / "c", objs, {"step": 0})
    expected = (random.gauss(0, 1), np.random.normal(), torch.rand(3))
    random.seed(0), np.random.seed(0), torch.manual_seed(0)
    load_checkpoint(tmp_path / "c", objs)
    got = (random.gauss(0, 1), np.random.normal(), torch.rand(3))
    assert got[0] == expected[0] and got[1] == expected[1] and torch.equal(got[2], expected[2])


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a GPU")
def test_cuda_generator_of_the_training_device_is_saved(tmp_path):
    device = torch.device("cuda", torch.cuda.device_count() - 1)
    torch.manual_seed(5)
    torch.rand(7, device=device)
    objs = TrainObjects(modules={"m": torch.nn.Linear(2, 2).to(device)}, device=device)
    save_checkpoint(tmp_path / "c", objs, {"step": 0})
    expected = torch.rand(5, device=device)
    torch.cuda.manual_seed_all(0)
    load_checkpoint(tmp_path / "c", objs)
    assert torch.equal(torch.rand(5, device=device), expected)


def test_history_past_the_checkpoint_and_a_torn_line_are_dropped(tmp_path):
    objs = _objects()
    run = TrainingRun(tmp_path)
    run.start(objs)
    for s in range(4):
        run.log({"step": s, "loss": float(s)})
    run.save(4, objs)
    run.log({"step": 4, "loss": 4.0})  # logged, then killed before the next checkpoint
    run.close()
    with open(tmp_path / "history.jsonl", "a") as f:
        f.write('{"step": 5, "lo')  # a write cut short
    again = TrainingRun(tmp_path)
    assert again.start(_objects())["step"] == 4
    assert [h["step"] for h in again.history()] == [0, 1, 2, 3]
    assert (tmp_path / "history.jsonl").read_text().endswith("\n")
    again.log({"step": 4, "loss": 40.0})
    again.close()
    lines = (tmp_path / "history.jsonl").read_text().splitlines()
    assert [json.loads(x)["step"] for x in lines] == [0, 1, 2, 3, 4] and json.loads(lines[-1])["loss"] == 40.0


def test_history_that_does_not_match_its_checkpoint_is_refused(tmp_path):
    objs = _objects()
    run = TrainingRun(tmp_path)
    run.start(objs)
    run.log({"step": 0, "loss": 1.0})
    run.save(2, objs)  # a checkpoint at step 2 with only step 0 logged
    run.close()
    with pytest.raises(TrainStateError, match="expected one for each of steps 0..1"):
        TrainingRun(tmp_path).start(_objects())
    (tmp_path / "history.jsonl").write_text('{"step": 0}\nnot json\n{"step": 1}\n')
    with pytest.raises(TrainStateError, match="line 2 is not JSON"):
        TrainingRun(tmp_path).start(_objects())


def test_only_the_newest_checkpoints_are_kept_and_a_step_is_written_once(tmp_path):
    objs = _objects()
    run = TrainingRun(tmp_path, keep=2)
    run.start(objs)
    for s in (1, 2, 3):
        run.log({"step": s - 1})
        run.save(s, objs, {"tag": s})
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == ["step-00000002", "step-00000003"]
    run.save(3, objs, {"tag": "again"})
    assert json.loads((run.latest() / "state.json").read_text())["counters"]["tag"] == 3


def test_other_settings_are_refused_and_no_resume_starts_over(tmp_path):
    objs = _objects()
    run = TrainingRun(tmp_path)
    run.start(objs, {"lr": 0.1, "dims": (1, 2)})
    run.log({"step": 0})
    run.save(1, objs)
    run.close()
    assert TrainingRun(tmp_path).start(_objects(), {"lr": 0.1, "dims": [1, 2]})["step"] == 1  # JSON-equal
    with pytest.raises(TrainStateError, match=r"lr: 0.1 -> 0.2"):
        TrainingRun(tmp_path).start(_objects(), {"lr": 0.2, "dims": [1, 2]})
    fresh = TrainingRun(tmp_path)
    assert fresh.start(_objects(), {"lr": 0.2}, resume=False) is None
    assert fresh.latest() is None and fresh.history() == []


@pytest.mark.slow  # a killed subprocess
def test_a_checkpoint_killed_while_being_written_is_never_resumed(tmp_path):
    """A real kill -9 inside the write of step 2: step 1 stays the newest complete checkpoint."""
    code = f"""
import os, signal, sys
sys.path.insert(0, {str(REPO)!r})
import torch
import advae_hub.train.checkpoint as ck
from advae_hub.train.state import TrainingRun, TrainObjects
objs = TrainObjects(modules={{"m": torch.nn.Linear(3, 3)}}, optimizers={{}})
run = TrainingRun({str(tmp_path)!r})
run.start(objs)
run.log({{"step": 0}})
run.save(1, objs)
real = ck.save_file
def dying(tensors, path, *a, **k):
    real(tensors, path, *a, **k)
    if path.endswith("rng.safetensors"):
        os.kill(os.getpid(), signal.SIGKILL)
ck.save_file = dying
run.log({{"step": 1}})
run.save(2, objs)
"""
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=120)
    assert res.returncode == -signal.SIGKILL, res.stderr.decode()[-2000:]
    leftovers = [p for p in (tmp_path / "checkpoints").iterdir() if p.name.startswith(".")]
    assert leftovers and (leftovers[0] / "modules" / "m.safetensors").exists()  # half of step 2 is on disk
    run = TrainingRun(tmp_path)
    assert run.latest().name == "step-00000001"
    assert run.start(TrainObjects(modules={"m": torch.nn.Linear(3, 3)}))["step"] == 1
    assert [p.name for p in (tmp_path / "checkpoints").iterdir()] == ["step-00000001"]  # temp dir cleaned up
    assert [h["step"] for h in run.history()] == [0]


def test_incomplete_or_mismatched_checkpoints_raise(tmp_path):
    objs = _objects()
    save_checkpoint(tmp_path / "c", objs, {"step": 1})
    with pytest.raises(CheckpointError, match="holds optimizers"):
        load_checkpoint(
            tmp_path / "c", TrainObjects(modules=objs.modules, schedulers=objs.schedulers, stateful=objs.stateful)
        )
    other = _objects()
    other.modules["model"] = torch.nn.Linear(2, 2)
    with pytest.raises(CheckpointError, match="module 'model' does not fit"):
        load_checkpoint(tmp_path / "c", other)
    (tmp_path / "c" / "state.json").unlink()
    with pytest.raises(CheckpointError, match="not a complete checkpoint"):
        load_checkpoint(tmp_path / "c", objs)
    bad = tmp_path / "run" / "checkpoints" / "step-00000003"
    bad.mkdir(parents=True)  # a directory under a checkpoint's name without its files is an error, not a start
    with pytest.raises(CheckpointError, match="not a complete checkpoint"):
        TrainingRun(tmp_path / "run").start(objs)


def test_schedule_by_steps_or_time_whichever_comes_first():
    now = [0.0]
    s = CheckpointSchedule(every_steps=5, every_s=10.0, clock=lambda: now[0])
    assert [k for k in range(1, 11) if s.due(k)] == [5, 10]
    now[0] = 10.0
    assert s.due(3)  # ten seconds since the last checkpoint
    s.written()
    now[0] = 19.0
    assert not s.due(7) and s.due(15)
    assert not CheckpointSchedule(None, None).due(10**6)
    for bad in ({"every_steps": 0}, {"every_s": 0}, {"every_steps": 2.5}):
        with pytest.raises(ValueError):
            CheckpointSchedule(**bad)


def test_shuffled_batches_follow_the_dataloader_order_and_resume_mid_epoch():
    loader = torch.utils.data.DataLoader(
        list(range(11)), batch_size=3, shuffle=True, drop_last=True, generator=torch.Generator().manual_seed(7)
    )
    expected = [[b.tolist() for b in loader] for _ in range(4)]
    sampler = ShuffledBatches(11, 3, torch.Generator().manual_seed(7))
    got = []
    for epoch in range(4):
        got.append([])
        for b in sampler:
            got[-1].append(b)
            sampler.advance()
            if epoch == 1 and len(got[-1]) == 2:
                saved = sampler.state_dict()
    assert got == expected
    resumed = ShuffledBatches(11, 3, torch.Generator().manual_seed(0))
    resumed.load_state_dict(saved)
    assert list(resumed) == expected[1][2:] and list(resumed) == expected[2]
    with pytest.raises(CheckpointError, match="not 12 in batches of 3"):
        ShuffledBatches(12, 3, torch.Generator()).load_state_dict(saved)
    with pytest.raises(ValueError, match="make no batch"):
        ShuffledBatches(2, 3, torch.Generator())


def test_atomic_writes_leave_the_old_content_on_failure(tmp_path):
    target = tmp_path / "d"
    atomic_dir_write(target, lambda t: (t / "a.txt").write_text("old"))

    def fail(t):
        (t / "a.txt").write_text("new")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        atomic_dir_write(target, fail)
    assert (target / "a.txt").read_text() == "old" and os.listdir(tmp_path) == ["d"]
    atomic_dir_write(target, lambda t: (t / "b.txt").write_text("new"))
    assert os.listdir(target) == ["b.txt"] and os.listdir(tmp_path) == ["d"]
    atomic_write_text(tmp_path / "f.txt", "one")
    atomic_write_text(tmp_path / "f.txt", "two")
    assert (tmp_path / "f.txt").read_text() == "two" and sorted(os.listdir(tmp_path)) == ["d", "f.txt"]
