"""Dataset cards of the episode datasets (HF dataset-card YAML front matter + prose), written as each recorded
dataset's README.md with the expert's measured success."""

from __future__ import annotations

from dataclasses import asdict

from ..data.card import front_matter
from .episodes import UNDIRECTED_TASK, EpisodeRecipe, features, task_string


def episode_card(recipe: EpisodeRecipe, expert_success_rate: float | None = None) -> str:
    sc = recipe.env.scene
    n = sc.n_objects
    if recipe.kind == "pick":
        what = (
            "Scripted pick demonstrations: in each episode the Panda arm picks up the object that stands in the "
            "instructed relation to the green reference cube."
        )
        tasks = ", ".join(f'"{task_string(r)}"' for r in recipe.relations)
    else:
        what = "Undirected interaction: the arm pushes and moves the objects around without a goal."
        tasks = f'"{UNDIRECTED_TASK}"'
    targets = ", ".join(recipe.target_objects) if recipe.target_objects else "any non-reference object"
    success = (
        "not applicable"
        if recipe.kind != "pick"
        else ("not measured" if expert_success_rate is None else f"{100 * expert_success_rate:.1f} % of the episodes")
    )
    expert = ", ".join(f"{k}={v}" for k, v in asdict(recipe.expert).items())
    objects = ", ".join(o.name for o in sc.catalog.objects)
    feats = "\n".join(f"- `{k}` ({v['dtype']}, shape {tuple(v['shape'])})" for k, v in features(recipe).items())
    left_out = (
        ", ".join(recipe.excluded_shapes)
        + " (the shapes of the condition's unseen objects: no episode shows one, so unseen still means unseen)"
        if recipe.excluded_shapes
        else "none"
    )
    return f"""{front_matter(recipe.name, recipe.n_episodes, ("sapien", "imitation-learning"))}

# {recipe.name} ({recipe.version})

{what} Recorded in SAPIEN by [advae_hub](https://github.com/advae-hub/advae_hub) in LeRobot format, one
LeRobot episode per episode, at {recipe.env.control_hz} Hz.

```python
from advae_hub.robot.episodes import load_episodes

episodes = load_episodes("{recipe.name}", version="{recipe.version}")  # cache, or recorded locally
episodes.lerobot  # the plain LeRobotDataset
```

## Recipe

| | |
|---|---|
| kind | {recipe.kind} |
| episodes | {recipe.n_episodes} (chunks of {recipe.chunk_size}) |
| seed | {recipe.seed} (layouts and instructions derive from (seed, episode index)) |
| instructions | {tasks} |
| instructed objects | {targets} |
| expert | {expert} |
| expert success | {success} |
| objects per scene | {n} of the catalog `{sc.catalog.name}` ({objects}) |
| shapes left out | {left_out} |
| camera image | {recipe.env.image_size}x{recipe.env.image_size} RGB video |

## Features

{feats}

`observation.boxes` are the objects' pixel boxes (reference first), `observation.target_index` the instructed
object's index in the scene (a training label; -1 in undirected episodes) and `episode.success` whether the
expert lifted it.

## Reproducing

`advae-hub record {recipe.name} --version {recipe.version}` records this exact set (resumable: kill it, rerun it).
"""
