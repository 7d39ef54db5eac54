"""LeRobot plugin for the `advae_tabletop` env: importing it registers the env type and its gym id (the code
is in advae_hub.robot.gym_env)."""

from advae_hub.robot.gym_env import TabletopPickEnv, TabletopPickEnvConfig

__all__ = ["TabletopPickEnv", "TabletopPickEnvConfig"]
