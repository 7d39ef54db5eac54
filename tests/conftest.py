"""Session fixtures: one SAPIEN renderer per session, one mini dataset rendered once, the Hub offline."""

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # tests never touch the network

import pytest


@pytest.fixture(scope="session", autouse=True)
def _isolated_cache(tmp_path_factory):
    cache = tmp_path_factory.mktemp("advae_cache")
    old = os.environ.get("ADVAE_HUB_CACHE")
    os.environ["ADVAE_HUB_CACHE"] = str(cache)
    yield cache
    if old is None:
        os.environ.pop("ADVAE_HUB_CACHE", None)
    else:
        os.environ["ADVAE_HUB_CACHE"] = old


@pytest.fixture(scope="session")
def renderer():
    from advae_hub.sim.layout import SceneConfig
    from advae_hub.sim.renderer import SceneRenderer

    return SceneRenderer(SceneConfig())


@pytest.fixture(scope="session")
def mini(renderer, _isolated_cache):
    """The registered mini dataset, rendered once through the public loader (offline, cache empty)."""
    from advae_hub import load_dataset
    from advae_hub.data.writer import render_dataset

    from .helpers import MINI

    render_dataset(MINI, renderer=renderer, progress=False)
    return load_dataset(MINI)


@pytest.fixture(scope="session")
def arm_env():
    """One Panda scene per session (the arm's physics and camera)."""
    from advae_hub.robot.env import TabletopArmEnv

    return TabletopArmEnv()


@pytest.fixture(scope="session")
def pick_mini(arm_env, tmp_path_factory):
    """The registered 8-episode pick dataset, recorded once per session."""
    from advae_hub.robot.episodes import load_episodes

    return load_episodes(
        "advae-hub/tabletop-pick-mini", root=tmp_path_factory.mktemp("ep") / "pick", progress=False, env=arm_env
    )


@pytest.fixture(scope="session")
def val(renderer, _isolated_cache):
    """The registered validation dataset (400 arrangements), rendered once."""
    from advae_hub import load_dataset
    from advae_hub.data.writer import render_dataset

    render_dataset("advae-hub/tabletop-relations-val", renderer=renderer, progress=False)
    return load_dataset("advae-hub/tabletop-relations-val")


@pytest.fixture(scope="session")
def ray_cluster():
    """One local Ray instance of 2 CPUs for the session's Ray tests (started on first use, ~10 s)."""
    ray = pytest.importorskip("ray", reason="the Ray tests need the ray extra: pip install 'advae-hub[ray]'")
    started = not ray.is_initialized()
    if started:
        # a small object store: jobs pass settings and paths, never arrays
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, object_store_memory=200 * 1024**2)
    yield ray
    if started:
        ray.shutdown()
