"""Closed-loop evaluation of LeRobot policies in the SAPIEN arm scene.

``held_out_tasks`` draws pick tasks the demos never saw (other seeds), for the seen or the unseen objects of
a Table 2 condition: under conditions 1 and 2 the "unseen" tasks are exactly those whose instructed object
was never picked in that condition's demos. ``evaluate_policy`` rolls a saved policy out on them and reports
the success rate (the instructed object, and only it, lifted), how close the gripper closed to the instructed
object, which object it closed on, and the relation head's choice; it saves a few rollout videos.
"""

from __future__ import annotations

import json
import warnings
import weakref
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from ..errors import ConfigError
from ..robot.episodes import EVAL_SPLITS as SPLITS
from ..robot.episodes import check_held_out
from ..sim.layout import RELATIONS
from ..utils.progress import progress_bar


@dataclass
class RolloutResult:
    """One closed-loop episode. ``reach_error_m``: horizontal distance from the tool centre to the instructed
    object when the policy first commands the gripper closed (NaN if it never does); ``closed_on``: the layout
    index of the object nearest the tool at that moment (-1 if never closed); ``selected``: the relation
    head's pick (None without a head); ``objects``: the catalog name of each layout index; ``lifted_during``:
    the objects that were up (as ``lifted`` counts it) at some step, so a failure that lifted the instructed
    object and let it go shows as such (None in records from before it was kept)."""

    success: bool
    target: int
    lifted: list[int]
    reach_error_m: float
    closed_on: int
    selected: int | None
    relation: str
    objects: list[str]
    frames: list[np.ndarray] = field(repr=False)
    lifted_during: list[int] | None = None

    @property
    def dropped_target(self) -> bool | None:
        """The instructed object was up at some step and is down at the end (None: ``lifted_during`` unknown)."""
        if self.lifted_during is None:
            return None
        return not self.success and self.target in self.lifted_during and self.target not in self.lifted


def observation_batch(obs, task: str, target: int | None = None, target_key: str = "observation.target_index") -> dict:
    """One arm-env observation as the unbatched LeRobot frame the policy's preprocessor expects; ``target``
    (the instructed object's layout index) is added only for policies that read it (an oracle)."""
    batch = {
        "observation.images.front": torch.from_numpy(obs.image).permute(2, 0, 1).float() / 255.0,
        "observation.state": torch.from_numpy(obs.state),
        "observation.boxes": torch.from_numpy(obs.boxes.reshape(-1)),
        "task": task,
    }
    if target is not None:
        batch[target_key] = torch.tensor([target], dtype=torch.int64)
    return batch


def rollout(policy, pre, post, env, layout, relation: str, max_steps: int = 50) -> RolloutResult:
    """Run the policy from the home pose on ``layout`` with the instruction for ``relation``."""
    from ..robot.env import EE_DIM, GRIPPER_OPEN
    from ..robot.episodes import task_string
    from ..robot.expert import LIFT_RISE, lifted_objects, picked_only
    from ..sim.layout import compute_relations

    target = int(compute_relations(env.cfg.scene, layout).target[RELATIONS.index(relation)])
    obs = env.reset(layout)
    z0 = obs.object_poses[:, 2].copy()
    policy.reset()
    frames, selected, reach, closed_on = [obs.image], None, float("nan"), -1
    peak = np.zeros_like(z0)  # each object's highest rise so far
    oracle = getattr(policy.config, "object_selection", None) == "oracle"  # told the target; no other policy is
    for _ in range(max_steps):
        batch = observation_batch(
            obs,
            task_string(relation),
            target if oracle else None,
            getattr(policy.config, "target_feature", "observation.target_index"),
        )
        with torch.no_grad():
            action = post(policy.select_action(pre(batch))).squeeze(0).cpu().numpy()
        if selected is None and getattr(policy, "last_selection", None) is not None:
            selected = int(policy.last_selection[0])  # the head's pick from the pass that made this action
        if closed_on < 0 and action[-1] < GRIPPER_OPEN / 2:  # the first command to close the gripper
            d = np.linalg.norm(obs.object_poses[:, :2] - obs.tcp[None, :2], axis=1)
            reach, closed_on = float(d[target]), int(np.argmin(d))
        obs = env.step_ee(action) if action.shape == (EE_DIM,) else env.step(action)  # end-effector or joints
        frames.append(obs.image)
        peak = np.maximum(peak, obs.object_poses[:, 2] - z0)
    lifted = [int(i) for i in lifted_objects(env, z0)]
    names = [env.cfg.scene.catalog.objects[int(i)].name for i in layout.object_ids]
    during = [int(i) for i in np.flatnonzero(peak >= LIFT_RISE)]
    return RolloutResult(
        picked_only(lifted, target), target, lifted, reach, closed_on, selected, relation, names, frames, during
    )


@dataclass(frozen=True)
class PolicyEvalConfig:
    """Attributes:
    condition: Table 2 condition (0, 1, 2) whose object split decides the instructed objects.
    split: ``seen`` (instructed objects the condition's demos pick) or ``unseen`` (the held-out ones; under
        condition 0 both are every object).
    n_layouts: rollouts; the instruction cycles through ``relations``.
    relations: the relations the instructions name (default: all four).
    seed: layout seed (the demo datasets use 31-47; keep evaluation seeds apart from those).
    max_steps: control steps per rollout (the expert needs 36).
    n_videos: rollouts saved as MP4 (and one PNG frame strip of them).
    object_selection: evaluate an ``advae_act`` policy with this ``object_selection`` instead of its own:
        ``oracle`` gives its ACT the instructed object (a teacher-forced policy's ACT was trained on exactly that,
        so this is its own upper bound: the gap to it is the head's), ``head`` lets its head pick. None: the
        policy's.
    hold_selection: evaluate an ``advae_act`` policy with its head's first pick held for the episode (True) or
        picked again every action chunk (False); None: the policy's own setting.
    selection: deprecated, replaced by ``object_selection`` (still read, with a FutureWarning).
    """

    condition: int = 0
    split: str = "unseen"
    n_layouts: int = 20
    relations: tuple[str, ...] = RELATIONS
    seed: int = 1000
    max_steps: int = 50
    n_videos: int = 2
    object_selection: str | None = None
    hold_selection: bool | None = None
    selection: str | None = None  # deprecated: read into object_selection, then None

    def __post_init__(self):
        if self.selection is not None:
            if self.object_selection not in (None, self.selection):
                raise ConfigError(
                    f"got object_selection={self.object_selection} and the deprecated selection={self.selection}: "
                    "give object_selection alone"
                )
            warnings.warn(
                f"PolicyEvalConfig's selection={self.selection} is deprecated: use object_selection={self.selection}",
                FutureWarning,
                stacklevel=3,
            )
            object.__setattr__(self, "object_selection", self.selection)
            object.__setattr__(self, "selection", None)
        self.validate()

    def validate(self) -> None:
        check_held_out(self.condition, self.split, self.relations)
        if self.n_layouts < 1 or self.max_steps < 1:
            raise ConfigError("n_layouts and max_steps must be >= 1")
        if self.object_selection not in (None, "head", "oracle"):
            raise ConfigError(
                f"object_selection must be head, oracle or null (the policy's own), got {self.object_selection!r}"
            )


@dataclass
class PolicyEvalRunConfig:
    """``advae-hub eval-policy``: roll every policy out on every split.

    policy: policy directories written by ``train_policy``.
    split: the object splits to evaluate, one run each (each run's ``eval.split``).
    output_dir: videos, frame strips, per-rollout records and ``policy_results.json``.
    eval: the rollouts of each run (``--eval.condition``, ``--eval.n_layouts``...).
    """

    policy: tuple[str, ...] = ()
    split: tuple[str, ...] = SPLITS
    output_dir: str = "outputs/eval-policy"
    eval: PolicyEvalConfig = field(default_factory=PolicyEvalConfig)

    def __post_init__(self):
        if not self.policy:
            raise ConfigError("eval-policy needs policy: one or more directories written by train-policy")
        if not self.split or any(s not in SPLITS for s in self.split):
            raise ConfigError(f"split must be a non-empty subset of {SPLITS}, got {list(self.split)}")

    def run_configs(self) -> list[PolicyEvalConfig]:
        return [replace(self.eval, split=s) for s in self.split]


# env -> {(condition, split, seed, n_layouts, relations): tasks}: every policy evaluated in one process on the
# same layouts (a study's variants of one seed) draws them once; sampling one plans the expert's reach (~1 s).
_HELD_OUT_TASKS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def held_out_tasks(env, cfg: PolicyEvalConfig) -> list[tuple[object, str]]:
    """(layout, relation) pairs whose instructed object belongs to the split and that the expert can reach; drawn
    once per env and (condition, split, seed, n_layouts, relations)."""
    from ..robot.episodes import held_out_task

    cfg.validate()
    key = (cfg.condition, cfg.split, cfg.seed, cfg.n_layouts, tuple(cfg.relations))
    drawn = _HELD_OUT_TASKS.setdefault(env, {})
    if key not in drawn:
        tasks = (held_out_task(env, cfg.condition, cfg.split, i, cfg.seed, cfg.relations) for i in range(cfg.n_layouts))
        drawn[key] = tuple((t.layout, t.relation) for t in tasks)
    return list(drawn[key])


def save_video(frames: list[np.ndarray], path: str | Path, fps: int = 10) -> Path:
    """Write RGB frames (H, W, 3 uint8) as an H.264 MP4 (PyAV, which LeRobot already depends on)."""
    import av

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    h, w = frames[0].shape[:2]
    with av.open(str(path), "w") as out:
        stream = out.add_stream("libx264" if "libx264" in av.codecs_available else "mpeg4", rate=fps)
        stream.width, stream.height, stream.pix_fmt = w, h, "yuv420p"
        for f in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(f), format="rgb24")):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
    return path


def summarize_rollouts(results: list[RolloutResult], by_relation: bool = True) -> dict:
    """Rates (the success rate with its 95 % Wilson interval, which stays honest at 0 or all successes in few
    rollouts), the median reach error of the rollouts that closed, and the same per instructed relation
    (``per_relation``)."""
    from ..eval.stats import wilson_interval

    n = len(results)

    def rate(xs):
        return float(np.mean(xs)) if len(xs) else float("nan")

    success = rate([r.success for r in results])
    closed_on_target = rate([r.closed_on == r.target for r in results])
    closed = rate([r.closed_on >= 0 for r in results])
    reach = [r.reach_error_m for r in results if np.isfinite(r.reach_error_m)]
    picks = [r.selected == r.target for r in results if r.selected is not None]
    # failures whose instructed object was up at some step and down at the end (unknown in older records)
    dropped = [r.dropped_target for r in results if r.dropped_target is not None]
    summary = {
        "n_rollouts": n,
        "success_rate": success,
        "wilson95": list(wilson_interval(sum(r.success for r in results), n)),
        "closed_on_target_rate": closed_on_target,
        "closed_rate": closed,
        "median_reach_error_m": float(np.median(reach)) if reach else None,
        "head_selection_accuracy": float(np.mean(picks)) if picks else None,
        "lifted_then_dropped_rate": float(np.mean(dropped)) if dropped else None,
    }
    if by_relation:
        summary["per_relation"] = {
            rel: summarize_rollouts([r for r in results if r.relation == rel], by_relation=False)
            for rel in RELATIONS
            if any(r.relation == rel for r in results)
        }
    return summary


def evaluate_policy(
    path: str | Path,
    cfg: PolicyEvalConfig | None = None,
    env=None,
    progress: bool = True,
    output_dir: str | Path | None = None,
    name: str | None = None,
) -> dict:
    """Roll a saved policy out on held-out tasks of ``cfg``'s condition and split; with ``output_dir``, writes
    ``<name>_c<condition>_<split>.json`` (``name``: the policy directory's; per-rollout records too), MP4s and a
    frame strip there."""
    from ..robot.env import TabletopArmEnv
    from .training import load_policy

    cfg = cfg or PolicyEvalConfig()
    policy, pre, post = load_policy(path)
    if cfg.object_selection is not None:
        if getattr(policy.config, "object_selection", "none") == "none" or (
            cfg.object_selection == "head" and not hasattr(policy, "selection_head")
        ):
            raise ConfigError(
                f"{path} is not an advae_act policy that can select with object_selection={cfg.object_selection!r}"
                " (a pixels-only policy selects no object; one without a head cannot use `head`)"
            )
        policy.config.object_selection = cfg.object_selection
    if cfg.hold_selection is not None:
        if not hasattr(policy, "selection_head"):
            raise ConfigError(f"{path} has no selection head: hold_selection applies to advae_act policies that select")
        policy.config.hold_selection = cfg.hold_selection
    env = env or TabletopArmEnv()
    tasks = held_out_tasks(env, cfg)
    results = []
    name = name or Path(path).name
    for layout, relation in progress_bar(
        tasks, desc=f"eval {name} c{cfg.condition}/{cfg.split}", unit="rollout", disable=not progress
    ):
        results.append(rollout(policy, pre, post, env, layout, relation, cfg.max_steps))
    report = {
        "policy": str(path),
        **{k: v for k, v in asdict(cfg).items() if k != "selection"},  # the deprecated field is None by now
        **summarize_rollouts(results),
        "rollouts": [{k: v for k, v in asdict(r).items() if k != "frames"} for r in results],
    }
    if output_dir:
        out = Path(output_dir)
        stem = f"{name}_c{cfg.condition}_{cfg.split}"
        strips = []
        for k, r in enumerate(results[: cfg.n_videos]):
            save_video(r.frames, out / f"{stem}_{k}.mp4", fps=env.cfg.control_hz)
            strips.append(np.concatenate(r.frames[:: max(1, len(r.frames) // 6)][:6], axis=1))
        if strips:
            import matplotlib

            matplotlib.use("Agg")
            import matplotlib.pyplot as plt

            plt.imsave(out / f"{stem}_rollouts.png", np.concatenate(strips, axis=0))
        out.mkdir(parents=True, exist_ok=True)
        (out / f"{stem}.json").write_text(json.dumps(report, indent=2))
    return report
