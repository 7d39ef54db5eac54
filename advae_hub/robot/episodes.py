"""Robot interaction episodes in LeRobot format, registered and loadable by name and version.

Two kinds: ``pick`` episodes, where the scripted expert carries out "pick up the object to the <relation> of
the green cube", and ``undirected`` episodes, where the arm pushes objects around without a goal. Every
frame stores the camera image, the joint state, the action, the task string, each object's pixel box and
pose, and the target's index in the layout (-1 without a goal), so relation crops can be cut from any frame.

Episodes are written in chunks, each a complete LeRobot dataset renamed into place when done, and merged
with LeRobot's ``aggregate_datasets``; a rerun after an interruption redoes only the unfinished chunk, and the
final directory appears (atomically) only when every chunk is there.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from ..paths import datasets_dir
from ..sim.layout import RELATIONS, compute_relations, sample_layout, scene_rng
from .env import ACTION_DIM, STATE_DIM, ArmEnvConfig, TabletopArmEnv
from .expert import PickExpert, WanderExpert, lifted_objects

MANIFEST = "meta/advae_hub_episodes.json"
KINDS = ("pick", "undirected")


def task_string(relation: str) -> str:
    return f"pick up the object to the {relation} of the green cube"


UNDIRECTED_TASK = "move the objects around without a goal"


@dataclass(frozen=True)
class EpisodeRecipe:
    """Attributes:
    name / version: registry key.
    kind: ``pick`` or ``undirected``.
    n_episodes: episodes to record; seed: layouts and choices derive from (seed, episode index).
    relations: instructions cycle through these relations (pick episodes).
    chunk_size: episodes per atomic chunk.
    env: the arm scene.
    """

    name: str
    version: str
    kind: str
    n_episodes: int
    seed: int
    relations: tuple[str, ...] = RELATIONS
    chunk_size: int = 10
    env: ArmEnvConfig = field(default_factory=ArmEnvConfig)

    def validate(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {self.kind!r}")
        bad = [r for r in self.relations if r not in RELATIONS]
        if bad or not self.relations:
            raise ValueError(f"relations must be a non-empty subset of {RELATIONS}, got {self.relations}")
        if self.n_episodes < 1 or self.chunk_size < 1:
            raise ValueError("n_episodes and chunk_size must be >= 1")

    def fingerprint(self) -> str:
        return json.dumps(asdict(self), sort_keys=True, default=str)


_EPISODES: dict[str, EpisodeRecipe] = {}


def register_episodes(recipe: EpisodeRecipe, overwrite: bool = False) -> EpisodeRecipe:
    recipe.validate()
    key = f"{recipe.name}@{recipe.version}"
    if key in _EPISODES and not overwrite:
        raise ValueError(f"{key} is already registered; pass overwrite=True or pick a new version")
    _EPISODES[key] = recipe
    return recipe


def list_episode_datasets() -> list[str]:
    return sorted(_EPISODES)


def get_episode_recipe(name: str, version: str | None = None) -> EpisodeRecipe:
    versions = sorted(k.split("@")[1] for k in _EPISODES if k.split("@")[0] == name)
    if not versions:
        raise KeyError(f"no episode dataset {name!r}; registered: {list_episode_datasets()}")
    v = version or versions[-1]
    if f"{name}@{v}" not in _EPISODES:
        raise KeyError(f"{name} has no version {v!r}; versions: {versions}")
    return _EPISODES[f"{name}@{v}"]


for _name, _kind, _n, _seed in (("advae-hub/tabletop-pick", "pick", 80, 31), ("advae-hub/tabletop-undirected", "undirected", 40, 37),
                                ("advae-hub/tabletop-pick-mini", "pick", 8, 41)):
    register_episodes(EpisodeRecipe(_name, "v1.0", _kind, _n, _seed, chunk_size=8 if _n == 8 else 10))


def features(recipe: EpisodeRecipe) -> dict:
    """Boxes and the target index carry the ``observation.`` prefix so LeRobot's policy processors pass them
    through to a policy (they drop other keys); the target index is a training label, absent at run time."""
    n = recipe.env.scene.n_objects
    s = recipe.env.image_size
    return {
        "observation.images.front": {"dtype": "video", "shape": (s, s, 3), "names": ["height", "width", "channels"]},
        "observation.state": {"dtype": "float32", "shape": (STATE_DIM,), "names": [f"q{i}" for i in range(STATE_DIM)]},
        "action": {"dtype": "float32", "shape": (ACTION_DIM,), "names": [f"q{i}" for i in range(7)] + ["gripper"]},
        "observation.boxes": {"dtype": "float32", "shape": (n * 4,), "names": None},
        "objects.pose": {"dtype": "float32", "shape": (n * 7,), "names": None},
        "objects.catalog_id": {"dtype": "int64", "shape": (n,), "names": None},
        "observation.target_index": {"dtype": "int64", "shape": (1,), "names": None},
        "episode.success": {"dtype": "int64", "shape": (1,), "names": None},
    }


def run_episode(env: TabletopArmEnv, recipe: EpisodeRecipe, index: int):
    """Roll the expert out for one episode; returns (frames, success). Each frame is a LeRobot frame dict."""
    for attempt in range(20):  # a layout whose target the arm cannot reach is redrawn (deterministically)
        rng = scene_rng(recipe.seed, index, attempt)
        layout = sample_layout(recipe.env.scene, rng)
        obs = env.reset(layout)
        z0 = obs.object_poses[:, 2].copy()
        if recipe.kind != "pick":
            target, task, actions = -1, UNDIRECTED_TASK, WanderExpert(env, rng).actions()
            break
        relation = recipe.relations[index % len(recipe.relations)]
        target = int(compute_relations(recipe.env.scene, layout).target[RELATIONS.index(relation)])
        try:
            task, actions = task_string(relation), PickExpert(env).plan(target)
            break
        except ValueError:
            continue
    else:
        raise RuntimeError(f"episode {index}: no reachable layout in 20 attempts; move ArmEnvConfig.robot_base closer")
    frames = []
    for a in actions:
        frames.append(_frame(obs, a, layout, target, task))
        obs = env.step(a)
    if not frames:  # every push was out of reach: keep one still frame so the episode is not empty
        home = np.asarray(recipe.env.home_qpos, dtype=np.float32)
        frames.append(_frame(obs, np.concatenate([home[:7], home[7:8]]), layout, target, task))
    lifted = lifted_objects(env, z0)
    success = bool(target >= 0 and list(lifted) == [target])
    for f in frames:
        f["episode.success"] = np.array([int(success)], dtype=np.int64)
    return frames, success


def _frame(obs, action, layout, target, task) -> dict:
    return {
        "observation.images.front": obs.image,
        "observation.state": obs.state,
        "action": np.asarray(action, dtype=np.float32),
        "observation.boxes": obs.boxes.reshape(-1),
        "objects.pose": obs.object_poses.reshape(-1),
        "objects.catalog_id": np.asarray(layout.object_ids, dtype=np.int64),
        "observation.target_index": np.array([target], dtype=np.int64),
        "task": task,
    }


def record_episodes(name: str | EpisodeRecipe, version: str | None = None, root: str | Path | None = None,
                    progress: bool = True, env: TabletopArmEnv | None = None) -> Path:
    """Record (or resume recording) a registered episode dataset; returns its directory."""
    from lerobot.datasets.aggregate import aggregate_datasets
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    recipe = name if isinstance(name, EpisodeRecipe) else get_episode_recipe(name, version)
    recipe.validate()
    final = Path(root) if root else datasets_dir() / recipe.name / recipe.version
    if (final / MANIFEST).exists():
        return final
    build = final.with_name(final.name + ".build")
    (build / "chunks").mkdir(parents=True, exist_ok=True)
    stamp = build / "recipe.json"
    if stamp.exists() and stamp.read_text() != recipe.fingerprint():
        raise RuntimeError(f"{build} holds a partial recording of a different recipe; delete it to start over")
    stamp.write_text(recipe.fingerprint())
    n_chunks = -(-recipe.n_episodes // recipe.chunk_size)
    done = {int(p.name.split("-")[1]) for p in (build / "chunks").glob("chunk-*") if ".tmp" not in p.name}
    successes = json.loads((build / "successes.json").read_text()) if (build / "successes.json").exists() else {}
    todo = [c for c in range(n_chunks) if c not in done]
    env = env or (TabletopArmEnv(recipe.env) if todo else None)
    with tqdm(total=recipe.n_episodes, initial=recipe.n_episodes - sum(_chunk_len(recipe, c) for c in todo),
              desc=f"record {recipe.name.split('/')[-1]}@{recipe.version}", unit="episode", disable=not progress) as bar:
        for c in todo:
            tmp = build / "chunks" / f"chunk-{c:05d}.tmp-{os.getpid()}"
            shutil.rmtree(tmp, ignore_errors=True)
            for stale in (build / "chunks").glob(f"chunk-{c:05d}.tmp-*"):
                shutil.rmtree(stale, ignore_errors=True)
            ds = LeRobotDataset.create(recipe.name, recipe.env.control_hz, features(recipe), root=tmp, use_videos=True)
            for i in range(c * recipe.chunk_size, min((c + 1) * recipe.chunk_size, recipe.n_episodes)):
                frames, ok = run_episode(env, recipe, i)
                for f in frames:
                    ds.add_frame(f)
                ds.save_episode()
                successes[str(i)] = ok
                bar.update(1)
            ds.finalize()
            (build / "successes.json").write_text(json.dumps(successes))
            os.rename(tmp, build / "chunks" / f"chunk-{c:05d}")
    merged = build / f"merged.tmp-{os.getpid()}"
    shutil.rmtree(merged, ignore_errors=True)
    chunks = [build / "chunks" / f"chunk-{c:05d}" for c in range(n_chunks)]
    aggregate_datasets(repo_ids=[recipe.name] * n_chunks, aggr_repo_id=recipe.name, roots=chunks, aggr_root=merged)
    rate = float(np.mean([successes[str(i)] for i in range(recipe.n_episodes)])) if recipe.kind == "pick" else None
    manifest = {"name": recipe.name, "version": recipe.version, "kind": recipe.kind, "n_episodes": recipe.n_episodes,
                "expert_success_rate": rate, "recipe": json.loads(recipe.fingerprint())}
    (merged / MANIFEST).write_text(json.dumps(manifest, indent=2))
    final.parent.mkdir(parents=True, exist_ok=True)
    os.rename(merged, final)
    shutil.rmtree(build, ignore_errors=True)
    return final


def _chunk_len(recipe: EpisodeRecipe, c: int) -> int:
    return min((c + 1) * recipe.chunk_size, recipe.n_episodes) - c * recipe.chunk_size


@dataclass
class InteractionEpisodes:
    """A recorded episode dataset: ``.lerobot`` is the plain LeRobotDataset."""

    recipe: EpisodeRecipe
    root: Path
    manifest: dict

    @property
    def lerobot(self):
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        if not hasattr(self, "_lerobot"):
            self._lerobot = LeRobotDataset(self.recipe.name, root=self.root, video_backend="pyav")
        return self._lerobot

    def relation_crops(self, frames, crop=None) -> tuple[torch.Tensor, torch.Tensor]:
        """Object and pair crops (as in the relation dataset) of the given global frame indices."""
        from ..data.crops import CropConfig, scene_crops

        n = self.recipe.env.scene.n_objects
        items = [self.lerobot[int(i)] for i in frames]
        images = torch.stack([it["observation.images.front"] for it in items])
        boxes = torch.stack([it["observation.boxes"].view(n, 4) for it in items])
        if (boxes < 0).any():
            raise ValueError("an object is hidden (by the arm) in one of these frames; pick frames where every box is visible")
        return scene_crops(images, boxes, crop or CropConfig())


def load_episodes(name: str, version: str | None = None, root: str | Path | None = None, progress: bool = True,
                  env: TabletopArmEnv | None = None) -> InteractionEpisodes:
    """Load an episode dataset by name and version, recording it locally when it is not there yet."""
    recipe = get_episode_recipe(name, version)
    path = record_episodes(recipe, root=root, progress=progress, env=env)
    manifest = json.loads((path / MANIFEST).read_text())
    if manifest["recipe"] != json.loads(recipe.fingerprint()):
        raise RuntimeError(f"{path} was recorded from a different recipe than {recipe.name}@{recipe.version}; move it away")
    return InteractionEpisodes(recipe, path, manifest)
