"""A Franka Panda at the relation tabletop: physics scene, scripted experts, LeRobot episode datasets."""

from .episodes import (
    EpisodeRecipe,
    InteractionEpisodes,
    list_episode_datasets,
    load_episodes,
    record_episodes,
    register_episodes,
)

__all__ = [
    "EpisodeRecipe",
    "InteractionEpisodes",
    "list_episode_datasets",
    "load_episodes",
    "record_episodes",
    "register_episodes",
]
