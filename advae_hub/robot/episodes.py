"""Robot interaction episodes in LeRobot format, registered and loadable by name and version.

Two kinds: ``pick`` episodes, where the scripted expert carries out "pick up the object to the <relation> of
the green cube", and ``undirected`` episodes, where the arm pushes objects around without a goal. Every
frame stores the camera image, the joint state, the action, the task string, each object's pixel box and
pose, and the target's index in the layout (-1 without a goal), so relation crops can be cut from any frame.

Episodes are written in chunks by the same machinery as the relation datasets (``advae_hub.utils.chunked``): each
chunk a complete LeRobot dataset renamed into place when done, merged with LeRobot's ``aggregate_datasets``;
a rerun after an interruption redoes only the unfinished chunk, and the final directory appears (atomically)
only when every chunk is there.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch

from ..data.integrity import check_lerobot_files
from ..data.splits import PAPER_CONDITIONS
from ..data.writer import DatasetIntegrityError
from ..errors import ConfigError
from ..paths import datasets_dir
from ..sim.layout import RELATIONS, Layout, check_layouts, compute_relations, sample_layout, scene_rng
from ..utils.chunked import ChunkedBuild
from ..utils.progress import progress_bar, quiet_libraries
from ..utils.registry import VersionedRegistry
from .env import ACTION_DIM, EE_DIM, EE_NAMES, STATE_DIM, ArmEnvConfig, TabletopArmEnv
from .expert import PickConfig, PickExpert, WanderExpert, lifted_objects, picked_only

MANIFEST = "meta/advae_hub_episodes.json"
SUCCESSES = "meta/advae_hub_successes.json"  # per chunk: which episodes the expert completed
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
    target_objects: catalog names that may be the instructed object (None: any); a layout whose target is
        another object is redrawn. The condition-1/2 demo sets use the training objects of that condition.
    expert: the pick expert's settings (v1.1 datasets grasp at the canonical yaw).
    ee_actions: also store each action as the end-effector target it commands (``action.ee``: tool centre point
        x, y, z, top-down yaw, gripper; ``TabletopArmEnv.tool_target``), for policies that act in Cartesian space
        or in the frame of the object they pick.
    excluded_shapes: the shapes the recipe's procedural catalog leaves out, so that a condition's unseen objects
        stay unseen (shown on the dataset card); empty for the paper's catalog.
    """

    name: str
    version: str
    kind: str
    n_episodes: int
    seed: int
    relations: tuple[str, ...] = RELATIONS
    chunk_size: int = 10
    env: ArmEnvConfig = field(default_factory=ArmEnvConfig)
    target_objects: tuple[str, ...] | None = None
    expert: PickConfig = field(default_factory=PickConfig)
    ee_actions: bool = False
    excluded_shapes: tuple[str, ...] = ()

    def validate(self) -> None:
        if self.kind not in KINDS:
            raise ConfigError(f"kind must be one of {KINDS}, got {self.kind!r}")
        bad = [r for r in self.relations if r not in RELATIONS]
        if bad or not self.relations:
            raise ConfigError(f"relations must be a non-empty subset of {RELATIONS}, got {self.relations}")
        if self.n_episodes < 1 or self.chunk_size < 1:
            raise ConfigError("n_episodes and chunk_size must be >= 1")
        self.target_ids()  # names an object the catalog lacks -> KeyError naming the catalog's objects

    def target_ids(self) -> np.ndarray | None:
        cat = self.env.scene.catalog
        return None if self.target_objects is None else np.asarray([cat.index(n) for n in self.target_objects])

    def fingerprint(self) -> str:
        d = asdict(self)
        # Fields added after the v1.0 datasets are left out while at their defaults, so those stay loadable.
        for key, default in (
            ("target_objects", None),
            ("expert", asdict(PickConfig())),
            ("ee_actions", False),
            ("excluded_shapes", ()),
        ):
            if d[key] == default:
                del d[key]
        if d.get("expert", {}).get("grasp_height", 0) is None:  # added with v1.3: older fingerprints lack it
            del d["expert"]["grasp_height"]
        if d.get("expert", {}).get("hold_steps", 1) == 0:  # added with the shapes v1.1 sets: older ones lack it
            del d["expert"]["hold_steps"]
        if d["env"]["scene"].get("recolor_seed", 0) is None:  # a relation-dataset option episodes leave off
            del d["env"]["scene"]["recolor_seed"]
        return json.dumps(d, sort_keys=True, default=str)


_EPISODES: VersionedRegistry[EpisodeRecipe] = VersionedRegistry("episode dataset")


def register_episodes(recipe: EpisodeRecipe, overwrite: bool = False) -> EpisodeRecipe:
    recipe.validate()
    return _EPISODES.register(recipe.name, recipe.version, recipe, overwrite=overwrite)


def list_episode_datasets() -> list[str]:
    return _EPISODES.keys()


def get_episode_recipe(name: str, version: str | None = None) -> EpisodeRecipe:
    """``name`` or ``name@version``; the newest version (``packaging.version`` order) when none is given."""
    return _EPISODES.get(name, version)


for _name, _kind, _n, _seed in (
    ("advae-hub/tabletop-pick", "pick", 80, 31),
    ("advae-hub/tabletop-undirected", "undirected", 40, 37),
    ("advae-hub/tabletop-pick-mini", "pick", 8, 41),
):
    register_episodes(EpisodeRecipe(_name, "v1.0", _kind, _n, _seed, chunk_size=8 if _n == 8 else 10))
# v1.1: the expert grasps at the canonical yaw (a policy can imitate it); the -c1/-c2 demo sets for the
# generalization conditions of Table 2 pick only the condition's training objects.
CANONICAL_EXPERT = PickConfig(canonical_yaw=True)
for _name, _n, _seed, _targets in (
    ("advae-hub/tabletop-pick", 80, 31, None),
    ("advae-hub/tabletop-pick-mini", 8, 41, None),
    ("advae-hub/tabletop-pick-c1", 80, 43, PAPER_CONDITIONS[1].train_objects),
    ("advae-hub/tabletop-pick-c2", 80, 47, PAPER_CONDITIONS[2].train_objects),
):
    register_episodes(
        EpisodeRecipe(
            _name,
            "v1.1",
            "pick",
            _n,
            _seed,
            chunk_size=8 if _n == 8 else 10,
            target_objects=_targets,
            expert=CANONICAL_EXPERT,
        )
    )
# v1.2: four times the demos of v1.1 (its 80 episodes are the first 80 of these: same seed), for the policy study.
for _name, _seed, _targets in (
    ("advae-hub/tabletop-pick-c1", 43, PAPER_CONDITIONS[1].train_objects),
    ("advae-hub/tabletop-pick-c2", 47, PAPER_CONDITIONS[2].train_objects),
):
    register_episodes(
        EpisodeRecipe(
            _name, "v1.2", "pick", 320, _seed, chunk_size=10, target_objects=_targets, expert=CANONICAL_EXPERT
        )
    )
# v1.3: the same layouts and instructions as v1.2, the expert grasping 6 mm above the table (PickConfig.grasp_height):
# it lifts the half-sphere whose dome escaped v1.2's grasp at the object centre.
LOW_GRASP_EXPERT = PickConfig(canonical_yaw=True, grasp_height=0.006)
for _name, _seed, _targets in (
    ("advae-hub/tabletop-pick-c1", 43, PAPER_CONDITIONS[1].train_objects),
    ("advae-hub/tabletop-pick-c2", 47, PAPER_CONDITIONS[2].train_objects),
):
    register_episodes(
        EpisodeRecipe(
            _name, "v1.3", "pick", 320, _seed, chunk_size=10, target_objects=_targets, expert=LOW_GRASP_EXPERT
        )
    )


# Shape-diverse demonstrations: each episode's objects are drawn from the paper's objects plus a procedural
# family of primitives and a generated mesh (sim.catalog.SHAPE_FAMILY) that leaves out every shape of the
# condition's unseen objects; the instructed object is anything but those unseen objects.
def shape_diverse_recipe(
    condition: int, n_episodes: int, seed: int, version: str = "v1.0", expert: PickConfig = LOW_GRASP_EXPERT
) -> EpisodeRecipe:
    from ..sim.catalog import excluded_shapes, paper_catalog, shape_family_catalog
    from ..sim.layout import SceneConfig

    cond = PAPER_CONDITIONS[condition]
    paper = paper_catalog()
    unseen = tuple(paper.objects[paper.index(n)] for n in cond.test_objects)
    exclude = excluded_shapes(unseen)
    catalog = shape_family_catalog(exclude, name=f"shape-family-c{condition}")
    targets = tuple(o.name for o in catalog.objects if not o.reference and o.name not in cond.test_objects)
    return EpisodeRecipe(
        f"advae-hub/tabletop-pick-c{condition}-shapes",
        version,
        "pick",
        n_episodes,
        seed,
        chunk_size=10,
        env=ArmEnvConfig(scene=SceneConfig(catalog=catalog, objects_per_scene=5, image_size=128)),
        target_objects=targets,
        expert=expert,
        ee_actions=True,
        excluded_shapes=exclude,
    )


# v1.1: the layouts and instructions of v1.0, the expert then holding the lifted object for 14 steps, so the
# demonstrations last as long as the study's rollouts (50 steps) and show what to do once the object is up.
HOLDING_EXPERT = PickConfig(canonical_yaw=True, grasp_height=0.006, hold_steps=14)
for _condition, _seed in ((1, 53), (2, 59)):
    register_episodes(shape_diverse_recipe(_condition, 320, _seed))
    register_episodes(shape_diverse_recipe(_condition, 320, _seed, "v1.1", HOLDING_EXPERT))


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
    } | ({"action.ee": {"dtype": "float32", "shape": (EE_DIM,), "names": list(EE_NAMES)}} if recipe.ee_actions else {})


def sample_pick_task(
    env: TabletopArmEnv,
    seed: int,
    index: int,
    relation: str,
    target_ids=None,
    attempts: int = 50,
    expert: PickConfig | None = None,
) -> tuple[Layout, int, list[np.ndarray]]:
    """A layout for "pick up the object to the <relation> of the green cube" whose target is one of
    ``target_ids`` (catalog ids; None: any) and that the expert can reach; returns (layout, target index, the
    expert's actions). The env is left reset to that layout. Redraws are deterministic in (seed, index)."""
    scene = env.cfg.scene
    for attempt in range(attempts):
        layout = sample_layout(scene, scene_rng(seed, index, attempt))
        target = int(compute_relations(scene, layout).target[RELATIONS.index(relation)])
        if target_ids is not None and int(layout.object_ids[target]) not in target_ids:
            continue
        env.reset(layout)
        try:
            return layout, target, PickExpert(env, expert).plan(target)
        except ValueError:
            continue
    raise RuntimeError(
        f"task {index}: no reachable layout with an allowed target in {attempts} attempts; move "
        "ArmEnvConfig.robot_base closer or allow more target objects"
    )


EVAL_SPLITS = ("seen", "unseen")


def check_held_out(condition: int, split: str, relations=RELATIONS) -> None:
    """Raise ValueError unless (condition, split, relations) name held-out pick tasks."""
    if condition not in PAPER_CONDITIONS:
        raise ValueError(f"condition must be one of {sorted(PAPER_CONDITIONS)}, got {condition}")
    if split not in EVAL_SPLITS:
        raise ValueError(f"split must be one of {EVAL_SPLITS}, got {split!r}")
    if not relations or any(r not in RELATIONS for r in relations):
        raise ValueError(f"relations must be a non-empty subset of {RELATIONS}, got {tuple(relations)}")


class HeldOutTask(NamedTuple):
    layout: Layout
    relation: str
    target: int  # layout index of the instructed object
    expert_actions: list[np.ndarray]  # the scripted expert's plan (what makes the task reachable)


def held_out_task(
    env: TabletopArmEnv,
    condition: int,
    split: str,
    index: int,
    seed: int = 1000,
    relations: tuple[str, ...] = RELATIONS,
) -> HeldOutTask:
    """The ``index``-th pick task no demo saw, the env left reset to it. Its instructed object is one of the
    ``split`` (``seen``: the objects the condition's demos pick, ``unseen``: the held-out ones) of Table 2
    condition ``condition``; instructions cycle through ``relations``. Keep ``seed`` apart from the demo
    sets' seeds (31-47)."""
    check_held_out(condition, split, relations)
    train_ids, test_ids = PAPER_CONDITIONS[condition].catalog_ids(env.cfg.scene.catalog)
    ids = train_ids if split == "seen" else test_ids
    relation = relations[index % len(relations)]
    seed = seed + 10 * condition + EVAL_SPLITS.index(split)  # distinct per (condition, split): no shared layout
    layout, target, actions = sample_pick_task(
        env, seed, index, relation, ids, expert=CANONICAL_EXPERT
    )  # the newest expert decides reachability
    return HeldOutTask(layout, relation, target, actions)


def run_episode(env: TabletopArmEnv, recipe: EpisodeRecipe, index: int):
    """Roll the expert out for one episode; returns (frames, success). Each frame is a LeRobot frame dict."""
    if recipe.kind == "pick":
        relation = recipe.relations[index % len(recipe.relations)]
        layout, target, actions = sample_pick_task(
            env, recipe.seed, index, relation, recipe.target_ids(), expert=recipe.expert
        )
        task = task_string(relation)
    else:
        rng = scene_rng(recipe.seed, index, 0)
        layout = sample_layout(recipe.env.scene, rng)
        env.reset(layout)
        target, task, actions = -1, UNDIRECTED_TASK, WanderExpert(env, rng).actions()
    obs = env.observe()
    z0 = obs.object_poses[:, 2].copy()
    frames = []
    for a in actions:
        frames.append(_frame(obs, a, layout, target, task))
        obs = env.step(a)
    if not frames:  # every push was out of reach: keep one still frame so the episode is not empty
        home = np.asarray(recipe.env.home_qpos, dtype=np.float32)
        frames.append(_frame(obs, np.concatenate([home[:7], home[7:8]]), layout, target, task))
    if recipe.ee_actions:
        for f in frames:
            f["action.ee"] = env.tool_target(f["action"])
    lifted = lifted_objects(env, z0)
    success = picked_only(lifted, target)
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


def record_episodes(
    name: str | EpisodeRecipe,
    version: str | None = None,
    root: str | Path | None = None,
    progress: bool = True,
    env: TabletopArmEnv | None = None,
    verbose: bool | None = None,
) -> Path:
    """Record (or resume recording) a registered episode dataset; returns its directory. LeRobot's and
    ``datasets``' own progress bars show only when ``verbose`` (None: the ``ADVAE_HUB_VERBOSE`` variable)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    recipe = name if isinstance(name, EpisodeRecipe) else get_episode_recipe(name, version)
    recipe.validate()
    final = Path(root) if root else datasets_dir() / recipe.name / recipe.version
    if (final / MANIFEST).exists():
        return final
    n_chunks = -(-recipe.n_episodes // recipe.chunk_size)
    build = ChunkedBuild(
        final, recipe.fingerprint(), f"{recipe.name}@{recipe.version}", DatasetIntegrityError, n_chunks=n_chunks
    )
    todo = [c for c in range(n_chunks) if c not in build.finished()]
    # Every episode's first layout before anything is written or the arm scene built (numpy, ~3 ms each).
    check_layouts(
        recipe.env.scene,
        recipe.seed,
        [i for c in todo for i in range(c * recipe.chunk_size, c * recipe.chunk_size + _chunk_len(recipe, c))],
        label=f"{recipe.name}@{recipe.version}",
    )
    build.claim()
    env = env or (TabletopArmEnv(recipe.env) if todo else None)

    def write(c: int, tmp: Path, bar) -> None:
        ds = LeRobotDataset.create(recipe.name, recipe.env.control_hz, features(recipe), root=tmp, use_videos=True)
        successes = {}
        for i in range(c * recipe.chunk_size, min((c + 1) * recipe.chunk_size, recipe.n_episodes)):
            frames, successes[str(i)] = run_episode(env, recipe, i)
            for f in frames:
                ds.add_frame(f)
            ds.save_episode()
            bar.update(1)
        ds.finalize()
        (tmp / SUCCESSES).write_text(json.dumps(successes))  # inside the chunk: renamed into place with it

    with (
        progress_bar(
            total=recipe.n_episodes,
            initial=recipe.n_episodes - sum(_chunk_len(recipe, c) for c in todo),
            desc=f"record {recipe.name.split('/')[-1]}@{recipe.version}",
            unit="episode",
            disable=not progress,
        ) as bar,
        quiet_libraries(verbose),
    ):
        # other processes recording the same set into this root share the chunks (utils.chunked)
        build.write_chunks(todo, lambda c, tmp: write(c, tmp, bar), skipped=lambda c: bar.update(_chunk_len(recipe, c)))

    def finish(merged: Path) -> None:
        successes = {}
        for p in build.finished().values():
            successes |= json.loads((p / SUCCESSES).read_text())
        rate = float(np.mean([successes[str(i)] for i in range(recipe.n_episodes)])) if recipe.kind == "pick" else None
        manifest = {
            "name": recipe.name,
            "version": recipe.version,
            "kind": recipe.kind,
            "n_episodes": recipe.n_episodes,
            "expert_success_rate": rate,
            "recipe": json.loads(recipe.fingerprint()),
        }
        (merged / MANIFEST).write_text(json.dumps(manifest, indent=2))
        from .card import episode_card  # here: card.py imports this module

        (merged / "README.md").write_text(episode_card(recipe, rate))

    return build.merge(recipe.name, n_chunks, finish, verbose=verbose)


def _chunk_len(recipe: EpisodeRecipe, c: int) -> int:
    return min((c + 1) * recipe.chunk_size, recipe.n_episodes) - c * recipe.chunk_size


@dataclass
class InteractionEpisodes:
    """A recorded episode dataset: ``.lerobot`` is the plain LeRobotDataset."""

    recipe: EpisodeRecipe
    root: Path
    manifest: dict
    verbose: bool | None = None  # show the libraries' own progress bars (None: ADVAE_HUB_VERBOSE)

    @property
    def lerobot(self):
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        if not hasattr(self, "_lerobot"):
            with quiet_libraries(self.verbose):
                self._lerobot = LeRobotDataset(self.recipe.name, root=self.root, video_backend="pyav")
        return self._lerobot

    def successful_episodes(self) -> list[int]:
        """Indices of the episodes whose expert lifted its target (every undirected episode)."""
        cols = self.lerobot.hf_dataset.select_columns(["episode_index", "episode.success"]).with_format("numpy")[:]
        ep, ok = np.asarray(cols["episode_index"]).reshape(-1), np.asarray(cols["episode.success"]).reshape(-1)
        if self.recipe.kind != "pick":
            return sorted(set(ep.tolist()))
        return sorted(set(ep[ok == 1].tolist()))

    @property
    def name(self) -> str:
        return self.recipe.name

    @property
    def version(self) -> str:
        return self.recipe.version

    def visible_frames(self) -> np.ndarray:
        """Global indices of the frames in which the arm hides no object (every box is a real box)."""
        boxes = self.lerobot.hf_dataset.select_columns(["observation.boxes"]).with_format("numpy")[:][
            "observation.boxes"
        ]
        return np.flatnonzero((np.asarray(boxes) >= 0).all(axis=1))

    def relation_crops(self, frames, crop=None) -> tuple[torch.Tensor, torch.Tensor]:
        """Object and pair crops (as in the relation dataset) of the given global frame indices."""
        from ..data.crops import CropConfig, scene_crops

        n = self.recipe.env.scene.n_objects
        items = [self.lerobot[int(i)] for i in frames]
        images = torch.stack([it["observation.images.front"] for it in items])
        boxes = torch.stack([it["observation.boxes"].view(n, 4) for it in items])
        if (boxes < 0).any():
            raise ValueError(
                "an object is hidden (by the arm) in one of these frames; pick frames where every box is visible"
            )
        return scene_crops(images, boxes, crop or CropConfig())

    def pairs(self, crop=None, scenes=None, progress: bool = True, batch: int = 64):
        """A ``PairCrops`` view of the relation crops of every frame in which the arm hides no object (``scenes``:
        a subset of those global frame indices), the interface the encoder trainer reads: training an encoder
        on it (``advae-hub finetune --episodes NAME``) adapts it to the arm's camera without any label."""
        from ..data.crops import CropConfig, to_uint8
        from ..data.loading import PairCrops

        crop = crop or CropConfig()
        frames = self.visible_frames() if scenes is None else np.asarray(scenes)
        objs, pairs = [], []
        for start in progress_bar(
            range(0, len(frames), batch), desc=f"crop {self.recipe.name} frames", disable=not progress
        ):
            o, p = self.relation_crops(frames[start : start + batch], crop)
            objs.append(to_uint8(o))
            pairs.append(to_uint8(p))
        if not objs:
            raise ValueError(f"{self.recipe.name} has no frame in which every object is visible")
        return PairCrops(torch.cat(objs), torch.cat(pairs), frames, crop)


def load_episodes(
    name: str,
    version: str | None = None,
    root: str | Path | None = None,
    progress: bool = True,
    env: TabletopArmEnv | None = None,
    verbose: bool | None = None,
) -> InteractionEpisodes:
    """Load an episode dataset by name and version, recording it locally when it is not there yet.
    ``verbose``: also show the libraries' own progress bars (None: the ``ADVAE_HUB_VERBOSE`` variable)."""
    recipe = get_episode_recipe(name, version)
    path = record_episodes(recipe, root=root, progress=progress, env=env, verbose=verbose)
    manifest = json.loads((path / MANIFEST).read_text())
    if manifest["recipe"] != json.loads(recipe.fingerprint()):
        raise DatasetIntegrityError(
            f"{path} was recorded from a different recipe than {recipe.name}@{recipe.version}; move it away"
        )
    where = "" if root is None or Path(root) == datasets_dir() / recipe.name / recipe.version else f" --root {path}"
    check_lerobot_files(
        path, f"delete {path} and run `advae-hub record {recipe.name} --version {recipe.version}{where}`"
    )
    return InteractionEpisodes(recipe, path, manifest, verbose)
