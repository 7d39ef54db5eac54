"""Resumable training state, shared by the encoder trainer (``advae_hub.train.trainer``) and policy training
(``advae_hub.policies.training``).

A run directory holds:

    checkpoints/step-00000120/   complete checkpoints (``advae_hub.train.checkpoint``), one directory per
                                 step, each written atomically under a new name; after a new one is in place
                                 the older ones are removed (``keep`` are kept). Resuming takes the newest.
                                 Names starting with "." are temp or trash directories of a killed write and
                                 are never read.
    history.jsonl                the loss history, one JSON object per training step ("step" counts from 0),
                                 appended as training goes (no quadratic rewrite). Everything up to a
                                 checkpoint's step is fsynced before that checkpoint is written; on resume the
                                 lines from the checkpoint's step on (written after it, before a kill) and a
                                 torn last line are dropped, so nothing is logged twice.

``TrainingRun`` ties these together with a ``CheckpointSchedule`` (every N steps and/or every T seconds);
``ShuffledBatches`` is a batch sampler whose position in an epoch is part of the saved state.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import time
from pathlib import Path

import torch

from ..errors import AdvaeHubError
from ..utils.io import atomic_write_text, fsync_dir
from .checkpoint import CheckpointError, TrainObjects, load_checkpoint, read_checkpoint_meta, save_checkpoint

__all__ = [
    "CheckpointError",
    "CheckpointSchedule",
    "HistoryLog",
    "ShuffledBatches",
    "TrainObjects",
    "TrainStateError",
    "TrainingRun",
]

CHECKPOINTS = "checkpoints"
HISTORY = "history.jsonl"
_STEP_DIR = re.compile(r"^step-(\d+)$")


class TrainStateError(AdvaeHubError, RuntimeError):
    """A run directory cannot be resumed as asked (other settings, a history that does not match)."""


class CheckpointSchedule:
    """When to write a checkpoint.

    After a training step that brings the step count to ``step``, a checkpoint is due when ``every_steps`` is
    set and ``step % every_steps == 0``, or when ``every_s`` is set and at least ``every_s`` seconds of wall
    time have passed since the last checkpoint (or since this process started or resumed the run), whichever
    comes first. ``None`` turns a rule off. A checkpoint resets the clock; the step rule stays aligned to
    multiples of ``every_steps``. Callers add their own forced checkpoints (an epoch's end, the last step).
    """

    def __init__(self, every_steps: int | None = None, every_s: float | None = None, clock=time.monotonic):
        if every_steps is not None and (not isinstance(every_steps, int) or every_steps < 1):
            raise ValueError(f"checkpoint step interval must be a positive integer or None, got {every_steps!r}")
        if every_s is not None and not every_s > 0:
            raise ValueError(f"checkpoint time interval must be positive seconds or None, got {every_s!r}")
        self.every_steps, self.every_s, self._clock = every_steps, every_s, clock
        self._last = clock()

    def due(self, step: int) -> bool:
        if self.every_steps is not None and step % self.every_steps == 0:
            return True
        return self.every_s is not None and self._clock() - self._last >= self.every_s

    def written(self) -> None:
        """Note that a checkpoint was just written (restarts the time interval)."""
        self._last = self._clock()


class HistoryLog:
    """An append-only JSONL file of per-step records."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._f = None

    def read(self) -> list[dict]:
        """The records; a torn last line (a write cut short by a kill) is left out."""
        if not self.path.exists():
            return []
        lines = self.path.read_bytes().split(b"\n")
        records = []
        for i, line in enumerate(lines):
            if not line.strip():
                continue
            try:
                records.append(json.loads(line))
            except json.JSONDecodeError:
                if i == len(lines) - 1:  # no newline after it: the last write was cut short
                    break
                raise TrainStateError(f"{self.path}: line {i + 1} is not JSON; the history is damaged") from None
        return records

    def truncate(self, n_steps: int) -> list[dict]:
        """Keep the records of steps ``0 .. n_steps - 1`` (rewriting the file atomically if anything else is in
        it) and return them; raises if any of those steps is missing."""
        records = self.read()
        kept = [r for r in records if r["step"] < n_steps]
        if [r["step"] for r in kept] != list(range(n_steps)):
            have = f"{len(kept)} records" + (f" (steps {kept[0]['step']}..{kept[-1]['step']})" if kept else "")
            raise TrainStateError(
                f"{self.path} has {have} before step {n_steps}, expected one for each of steps "
                f"0..{n_steps - 1}: the history does not belong to this checkpoint"
            )
        if self.path.exists() and (len(kept) != len(records) or not self.path.read_bytes().endswith(b"\n")):
            atomic_write_text(self.path, "".join(json.dumps(r) + "\n" for r in kept))
        return kept

    def append(self, record: dict) -> None:
        """Append one record (flushed to the OS at once: a killed process loses none of it)."""
        if self._f is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._f = open(self.path, "a", encoding="utf-8")  # noqa: SIM115  (open across appends; close() shuts it)
        self._f.write(json.dumps(record) + "\n")
        self._f.flush()

    def sync(self) -> None:
        """fsync what was appended (before a checkpoint that counts on it)."""
        if self._f is not None:
            os.fsync(self._f.fileno())

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None


def _json_normal(value):
    return json.loads(json.dumps(value))


class TrainingRun:
    """A resumable run in directory ``root`` (see the module docstring).

    Use::

        run = TrainingRun(out, every_steps=50, every_s=300)
        counters = run.start(objects, settings)          # restores objects; None for a fresh run
        ...each step: run.log({"step": i, **losses}); if run.due(i + 1): run.save(i + 1, objects, counters)
        history = run.history()

    ``settings`` (JSON) describe what must not change between the interrupted run and its resumption; a
    checkpoint written with other settings is refused with a ``TrainStateError`` rather than continued.
    ``writer=False`` (ranks other than 0 in data-parallel training) restores but never writes.
    """

    def __init__(
        self,
        root: str | Path,
        *,
        every_steps: int | None = None,
        every_s: float | None = None,
        keep: int = 1,
        writer: bool = True,
    ):
        if keep < 1:
            raise ValueError(f"keep must be at least 1, got {keep}")
        self.root = Path(root)
        self.checkpoints = self.root / CHECKPOINTS
        self.schedule = CheckpointSchedule(every_steps, every_s)
        self.keep, self.writer = keep, writer
        self.log_file = HistoryLog(self.root / HISTORY)
        self.settings = None

    def _step_dirs(self) -> list[tuple[int, Path]]:
        if not self.checkpoints.is_dir():
            return []
        found = []
        for p in self.checkpoints.iterdir():
            m = _STEP_DIR.match(p.name)
            if m and p.is_dir():
                found.append((int(m.group(1)), p))
        return sorted(found)

    def latest(self) -> Path | None:
        """The newest complete checkpoint, or None."""
        dirs = self._step_dirs()
        return dirs[-1][1] if dirs else None

    def _clean(self) -> None:
        """Remove temp and trash directories left by a killed write."""
        leftovers = list(self.root.glob(".trash-*")) if self.root.is_dir() else []
        if self.checkpoints.is_dir():
            leftovers += [p for p in self.checkpoints.iterdir() if p.name.startswith(".")]
        for p in leftovers:
            shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)

    def start(self, objects: TrainObjects, settings: dict | None = None, resume: bool = True) -> dict | None:
        """Resume from the newest complete checkpoint (restore ``objects``, keep the history up to its step)
        and return its counters, or start afresh (``None``). ``resume=False`` deletes an earlier run's
        checkpoints and history first."""
        self.settings = _json_normal(settings)
        if self.writer:
            self._clean()
        if not resume:
            if self.writer:
                self._trash_checkpoints()
                self.log_file.path.unlink(missing_ok=True)
            self.schedule.written()
            return None
        ckpt = self.check(settings)
        if ckpt is None:
            if self.writer:
                self.log_file.truncate(0)  # a run killed before its first checkpoint starts over
            self.schedule.written()
            return None
        meta = load_checkpoint(ckpt, objects)
        step = meta["counters"]["step"]
        if self.writer:
            self.log_file.truncate(step)
        self.schedule.written()
        return meta["counters"]

    def check(self, settings: dict | None = None) -> Path | None:
        """The checkpoint ``start`` would resume (None for none), after checking that it was written with
        ``settings``; call it early to refuse a mismatch before expensive set-up."""
        ckpt = self.latest()
        if ckpt is None:
            return None
        saved, settings = read_checkpoint_meta(ckpt)["settings"], _json_normal(settings)
        if saved != settings:
            old, new = saved or {}, settings or {}
            diff = ", ".join(
                f"{k}: {old.get(k)!r} -> {new.get(k)!r}"
                for k in sorted(set(old) | set(new))
                if old.get(k) != new.get(k)
            )
            raise TrainStateError(
                f"{ckpt} was written with other settings ({diff}); resume with the same ones, "
                f"start over (resume=False), or use another output directory"
            )
        return ckpt

    def log(self, record: dict) -> None:
        """Append one step's record (it must hold "step")."""
        self._check_writer()
        if "step" not in record:
            raise ValueError("a history record needs its 'step'")
        self.log_file.append(record)

    def due(self, step: int) -> bool:
        """Whether a checkpoint is due after ``step`` steps (``CheckpointSchedule``)."""
        return self.schedule.due(step)

    def save(self, step: int, objects: TrainObjects, counters: dict | None = None) -> Path:
        """Write the checkpoint of step ``step`` (counters get ``"step": step``), then drop older ones.

        A step already checkpointed is not written again (its state is the same on every run)."""
        self._check_writer()
        target = self.checkpoints / f"step-{step:08d}"
        if not target.exists():
            self.log_file.sync()  # the history up to this step is on disk before the checkpoint that needs it
            save_checkpoint(target, objects, {**(counters or {}), "step": step}, self.settings)
        self.schedule.written()
        for _, old in self._step_dirs()[: -self.keep]:
            trash = old.with_name(f".trash-{old.name}-{os.getpid()}")
            os.rename(old, trash)  # never half-deleted under a checkpoint's name
            shutil.rmtree(trash, ignore_errors=True)
        fsync_dir(self.checkpoints)
        return target

    def history(self) -> list[dict]:
        """Every record logged in this run so far (across resumptions)."""
        return self.log_file.read()

    def close(self) -> None:
        self.log_file.close()

    def remove(self) -> None:
        """Delete the checkpoints and the history (once the run's result is saved elsewhere), and ``root`` if
        that leaves it empty."""
        self._check_writer()
        self.close()
        self._trash_checkpoints()
        self.log_file.path.unlink(missing_ok=True)
        try:
            self.root.rmdir()
        except OSError:
            pass

    def _trash_checkpoints(self) -> None:
        """Delete all checkpoints; renamed away first, so a kill mid-delete leaves no partial one behind."""
        if self.checkpoints.exists():
            trash = self.root / f".trash-{CHECKPOINTS}-{os.getpid()}"
            os.rename(self.checkpoints, trash)
            shutil.rmtree(trash, ignore_errors=True)

    def _check_writer(self) -> None:
        if not self.writer:
            raise RuntimeError("this TrainingRun was opened with writer=False (not rank 0): it cannot write")


class ShuffledBatches(torch.utils.data.Sampler):
    """Shuffled, drop-last batches of indices (a ``batch_sampler``) whose place in an epoch is saved state.

    Each epoch draws from ``generator`` exactly what ``DataLoader(shuffle=True, drop_last=True, generator=g)``
    draws with ``num_workers=0`` (the loader's worker seed, RandomSampler's permutation, and the empty
    permutation that ends it), so it yields the batches that loader did. Give the DataLoader another generator
    for its worker seeds. The training loop calls ``advance()`` for every batch it has trained on (workers may
    fetch ahead); ``state_dict`` holds the generator as the current epoch began and that count, and after
    ``load_state_dict`` the next epoch replays that permutation and skips the batches already trained on.
    """

    def __init__(self, n: int, batch_size: int, generator: torch.Generator):
        if batch_size < 1 or n < batch_size:
            raise ValueError(f"{n} items make no batch of {batch_size}")
        self.n, self.batch_size, self.generator = n, batch_size, generator
        self._epoch_start: torch.Tensor | None = None
        self._taken = 0
        self._replay = False

    def __len__(self) -> int:
        return self.n // self.batch_size

    def __iter__(self):
        g = self.generator
        if self._replay:
            self._replay = False
            g.set_state(self._epoch_start)
        else:
            self._epoch_start, self._taken = g.get_state(), 0
        skip = self._taken
        torch.empty((), dtype=torch.int64).random_(generator=g)
        perm = torch.randperm(self.n, generator=g).tolist()
        torch.randperm(self.n, generator=g)
        for b in range(skip, len(self)):
            yield perm[b * self.batch_size : (b + 1) * self.batch_size]

    def advance(self) -> None:
        """One more batch of the current epoch has been trained on."""
        self._taken += 1

    def state_dict(self) -> dict:
        start = self.generator.get_state() if self._epoch_start is None else self._epoch_start
        return {"epoch_start": start.clone(), "taken": self._taken, "n": self.n, "batch_size": self.batch_size}

    def load_state_dict(self, state: dict) -> None:
        if (state["n"], state["batch_size"]) != (self.n, self.batch_size):
            raise CheckpointError(
                f"sampler state is for {state['n']} items in batches of {state['batch_size']}, "
                f"not {self.n} in batches of {self.batch_size}"
            )
        self._epoch_start, self._taken, self._replay = state["epoch_start"].clone(), int(state["taken"]), True
