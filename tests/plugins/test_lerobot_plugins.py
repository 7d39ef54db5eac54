"""The LeRobot plugin distributions: `lerobot-train --policy.type=advae_act` and `lerobot-eval
--env.type=advae_tabletop` through the venv's real console scripts, and the gym env they evaluate in."""

import dataclasses
import importlib.metadata
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from advae_hub.robot.gym_env import TabletopPickEnv, TabletopPickEnvConfig

# training and rolling out policies (a recorded demo set, ACT steps): the slow tier
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
PLUGINS = ("lerobot_policy_advae_act", "lerobot_policy_advae_diffusion", "lerobot_env_advae_tabletop")
EPISODE_LENGTH = 4  # control steps per lerobot-eval episode


def _cli_env() -> dict:
    return os.environ | {"PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1"}


def _run(args: list[str], cwd: Path, timeout: int = 600) -> subprocess.CompletedProcess:
    exe = BIN / args[0]
    if not exe.exists():
        pytest.fail(f"{exe} is missing: run scripts/setup.sh to install lerobot into this venv")
    p = subprocess.run([str(exe), *args[1:]], cwd=cwd, env=_cli_env(), capture_output=True, text=True, timeout=timeout)
    assert p.returncode == 0, f"{args[0]} failed ({p.returncode}):\n{p.stdout[-3000:]}\n{p.stderr[-6000:]}"
    return p


def _train(policy_flags: list[str], demos, out: Path, cwd: Path) -> subprocess.CompletedProcess:
    """``lerobot-train`` of the policy ``policy_flags`` describe, 2 steps of batch 2 on CPU on the recorded
    ``demos`` (recipe, root), checkpointed at its last step into ``out``."""
    recipe, root = demos
    return _run(
        [
            "lerobot-train",
            *policy_flags,
            "--policy.device=cpu",
            "--policy.push_to_hub=false",
            f"--dataset.repo_id={recipe.name}",
            f"--dataset.root={root}",
            "--dataset.video_backend=pyav",
            "--steps=2",
            "--batch_size=2",
            "--save_freq=2",
            "--log_freq=1",
            "--num_workers=0",
            "--wandb.enable=false",
            f"--output_dir={out}",
        ],
        cwd=cwd,
    )


def _evaluate(ckpt: Path, out: Path, cwd: Path, n_episodes: int, env_flags: tuple[str, ...] = ()) -> dict:
    """``lerobot-eval`` of the policy saved at ``ckpt`` in the advae_tabletop env (``env_flags`` beside the
    episode length); its ``eval_info.json``."""
    _run(
        [
            "lerobot-eval",
            "--env.type=advae_tabletop",
            *env_flags,
            f"--env.episode_length={EPISODE_LENGTH}",
            f"--policy.path={ckpt}",
            f"--eval.n_episodes={n_episodes}",
            "--eval.batch_size=1",
            "--seed=0",
            f"--output_dir={out}",
        ],
        cwd=cwd,
    )
    return json.loads((out / "eval_info.json").read_text())


SEEN_C1 = ("--env.condition=1", "--env.split=seen")


@pytest.fixture(scope="module", autouse=True)
def _plugins_installed():
    missing = []
    for name in PLUGINS:
        try:
            importlib.metadata.distribution(name)
        except importlib.metadata.PackageNotFoundError:
            missing.append(name)
    if missing:
        pytest.fail(
            f"plugin distributions {missing} are not installed in {sys.prefix}: run scripts/setup.sh "
            "(or pip install -e plugins/<name>)"
        )


def test_lerobot_discovers_both_plugins_by_distribution_name(tmp_path):
    """A fresh interpreter, as lerobot-train/-eval start: nothing of advae_hub imported until lerobot's own
    plugin discovery imports the distributions."""
    code = (
        "import json, sys\n"
        "from lerobot.utils.import_utils import register_third_party_plugins\n"
        "from lerobot.configs.policies import PreTrainedConfig\n"
        "from lerobot.envs.configs import EnvConfig\n"
        "before = [m for m in sys.modules if m.startswith('advae_hub')]\n"
        "register_third_party_plugins()\n"
        "print(json.dumps({'before': before, 'policies': list(PreTrainedConfig.get_known_choices()),\n"
        "                  'envs': list(EnvConfig.get_known_choices()), 'modules': sorted(sys.modules)}))\n"
    )
    p = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, env=_cli_env(), capture_output=True, text=True, timeout=300
    )
    assert p.returncode == 0, p.stderr[-4000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert out["before"] == []
    assert {"advae_act", "advae_diffusion"} <= set(out["policies"]) and "advae_tabletop" in out["envs"]
    assert set(PLUGINS) <= set(out["modules"])


def test_env_features_are_the_recorded_datasets_runtime_features():
    from lerobot.envs.utils import env_to_policy_features
    from lerobot.utils.feature_utils import dataset_to_policy_features

    from advae_hub.robot.episodes import features, get_episode_recipe

    recorded = dataset_to_policy_features(features(get_episode_recipe("advae-hub/tabletop-pick", "v1.1")))
    env = env_to_policy_features(TabletopPickEnvConfig())
    # Everything a policy sees at run time; the target index is a training label only.
    assert set(env) == {"observation.images.front", "observation.state", "observation.boxes", "action"}
    assert set(recorded) - set(env) == {"observation.target_index"}
    for key, ft in env.items():
        assert (ft.type, tuple(ft.shape)) == (recorded[key].type, tuple(recorded[key].shape)), key


def test_env_config_rejects_bad_values():
    with pytest.raises(ValueError, match="split must be"):
        TabletopPickEnvConfig(split="novel")
    with pytest.raises(ValueError, match="condition must be"):
        TabletopPickEnvConfig(condition=3)
    with pytest.raises(ValueError, match="relations must be"):
        TabletopPickEnvConfig(relations=["above"])
    with pytest.raises(ValueError, match="fps must divide"):
        TabletopPickEnvConfig(fps=7)


def test_gym_env_serves_evaluate_policys_tasks_and_its_success_rule(arm_env):
    import gymnasium as gym

    from advae_hub.policies.evaluation import PolicyEvalConfig, held_out_tasks
    from advae_hub.robot.episodes import held_out_task, task_string

    cfg = TabletopPickEnvConfig(condition=1, split="unseen", episode_length=36)
    expected = held_out_tasks(arm_env, PolicyEvalConfig(condition=1, split="unseen", n_layouts=2))
    expert = held_out_task(arm_env, 1, "unseen", 1).expert_actions
    assert len(expert) == cfg.episode_length  # the expert's plan fills the episode exactly
    ref = arm_env.reset(expected[1][0])
    env = gym.make(cfg.gym_id, disable_env_checker=True, **cfg.gym_kwargs)
    obs, info = env.reset(seed=1)
    base = env.unwrapped
    assert info["task_index"] == 1 and base.task_description == task_string(expected[1][1])
    assert np.array_equal(base.held_out.layout.positions, expected[1][0].positions)
    assert np.array_equal(obs["pixels"]["front"], ref.image) and obs["pixels"]["front"].dtype == np.uint8
    assert np.array_equal(obs["agent_pos"], ref.state) and np.array_equal(obs["boxes"], ref.boxes.reshape(-1))
    assert env.observation_space.contains(obs)

    # The expert's plan succeeds, judged only on the last step (as evaluate_policy judges after max_steps).
    for k, a in enumerate(expert):
        obs, reward, terminated, truncated, info = env.step(a.astype(np.float32))
        last = k == len(expert) - 1
        assert (truncated, terminated, info["is_success"], reward) == (
            (True, False, True, 1.0) if last else (False, False, False, 0.0)
        )
    assert np.array_equal(env.render(), obs["pixels"]["front"])

    # Holding the home pose lifts nothing: a failure. reset() without a seed moves on to the next task.
    env.reset(seed=1)
    home = np.asarray(arm_env.cfg.home_qpos[:8], dtype=np.float32)
    for _ in range(cfg.episode_length):
        _, reward, _, truncated, info = env.step(home)
    assert truncated and not info["is_success"] and reward == 0.0
    _, info = env.reset()
    assert info["task_index"] == 2 and base.held_out.relation == "top"
    with pytest.raises(ValueError, match="split must be"):
        TabletopPickEnv(split="novel")


# ---- the real CLIs ----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def tiny_demos(arm_env, tmp_path_factory):
    """A 2-episode pick dataset in the format of the registered ones."""
    from advae_hub.robot.episodes import get_episode_recipe, record_episodes

    recipe = dataclasses.replace(
        get_episode_recipe("advae-hub/tabletop-pick-mini", "v1.1"),
        name="advae-hub/test-pick-tiny",
        n_episodes=2,
        chunk_size=2,
    )
    return recipe, record_episodes(recipe, root=tmp_path_factory.mktemp("demos") / "pick", progress=False, env=arm_env)


@pytest.fixture(scope="module")
def lerobot_trained(tiny_demos, tmp_path_factory):
    from advae_hub.models import ADVAE

    work = tmp_path_factory.mktemp("lerobot_train")
    torch.manual_seed(0)
    encoder = ADVAE(hidden_dims=(8, 8, 16, 16, 16), latent_dim=16).eval().save_pretrained(work / "encoder")
    out = work / "run"
    flags = ["--policy.type=advae_act", f"--policy.encoder={encoder}", "--policy.dim_model=32"]
    p = _train(flags + ["--policy.dim_feedforward=64", "--policy.n_heads=2"], tiny_demos, out, cwd=work)
    return out, p.stdout + p.stderr


def test_lerobot_train_trains_advae_act_without_discover_packages_path(lerobot_trained, tiny_demos):
    from safetensors.torch import load_file

    from advae_hub.policies.training import load_policy

    out, log = lerobot_trained
    ckpt = out / "checkpoints" / "000002" / "pretrained_model"
    assert (out / "checkpoints" / "last").resolve() == ckpt.parent.resolve()
    assert json.loads((ckpt / "config.json").read_text())["type"] == "advae_act"
    assert json.loads((ckpt.parent / "training_state" / "training_step.json").read_text())["step"] == 2
    assert "selection_loss" in log  # the policy's own loss term reached lerobot's training log
    policy, pre, _ = load_policy(ckpt)
    saved = load_file(ckpt / "model.safetensors")
    assert saved and all(torch.equal(policy.state_dict()[k], v) for k, v in saved.items())
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    recipe, root = tiny_demos
    item = LeRobotDataset(recipe.name, root=root, video_backend="pyav")[0]
    batch = {k: item[k] for k in ("observation.images.front", "observation.state", "observation.boxes")} | {
        "task": item["task"]
    }
    chunk = policy.predict_action_chunk(pre(batch))
    assert chunk.shape == (1, policy.config.chunk_size, 8) and torch.isfinite(chunk).all()


def test_lerobot_eval_measures_the_trained_policy_on_our_tasks(lerobot_trained, arm_env, tmp_path):
    import av

    from advae_hub.policies.evaluation import PolicyEvalConfig, evaluate_policy, held_out_tasks

    ckpt = lerobot_trained[0] / "checkpoints" / "last" / "pretrained_model"
    info = _evaluate(ckpt, tmp_path / "eval", tmp_path, n_episodes=2, env_flags=SEEN_C1)
    (task,) = info["per_task"]
    successes = task["metrics"]["successes"]
    assert task["task_group"] == "advae_tabletop" and info["overall"]["n_episodes"] == 2 and len(successes) == 2
    assert info["overall"]["pc_success"] == pytest.approx(100.0 * np.mean(successes))
    # The same policy on the same two tasks through advae_hub's own closed loop decides the same outcomes.
    cfg = PolicyEvalConfig(condition=1, split="seen", n_layouts=2, max_steps=EPISODE_LENGTH, n_videos=0)
    ours = evaluate_policy(ckpt, cfg, env=arm_env, progress=False)
    assert [r["success"] for r in ours["rollouts"]] == successes
    # Each episode's video starts on its task's layout: nearer to it than to the other task, or to the tasks of
    # the env's default condition and split (what --env.condition/--env.split would give if ignored).
    starts = [arm_env.reset(lay).image.astype(np.float32) for lay, _ in held_out_tasks(arm_env, cfg)]
    defaults = [
        arm_env.reset(lay).image.astype(np.float32) for lay, _ in held_out_tasks(arm_env, PolicyEvalConfig(n_layouts=2))
    ]
    for k, path in enumerate(task["metrics"]["video_paths"]):  # one frame per control step, from the env's camera
        with av.open(path) as video:
            frames = [f.to_ndarray(format="rgb24") for f in video.decode(video=0)]
        assert len(frames) == EPISODE_LENGTH and frames[0].shape == (128, 128, 3)
        dist = [float(np.abs(frames[0] - img).mean()) for img in (starts[k], starts[1 - k], *defaults)]
        assert dist[0] < min(dist[1:]), dist


def test_lerobot_eval_measures_a_stock_lerobot_policy(tiny_demos, tmp_path):
    """Stock ACT (images and joint state) trained by lerobot-train on the recorded demos runs in the env too."""
    flags = ["--policy.type=act", "--policy.pretrained_backbone_weights=null", "--policy.dim_model=32"]
    flags += ["--policy.dim_feedforward=64", "--policy.n_heads=2", "--policy.n_encoder_layers=1"]
    flags += ["--policy.n_decoder_layers=1", "--policy.chunk_size=5", "--policy.n_action_steps=5"]
    _train(flags, tiny_demos, tmp_path / "act", cwd=tmp_path)
    ckpt = tmp_path / "act" / "checkpoints" / "last" / "pretrained_model"
    features = json.loads((ckpt / "config.json").read_text())["input_features"]
    assert {"observation.images.front", "observation.state"} <= set(features)
    info = _evaluate(ckpt, tmp_path / "eval", tmp_path, n_episodes=1)
    assert info["overall"]["n_episodes"] == 1 and info["overall"]["pc_success"] in (0.0, 100.0)


def test_the_diffusion_family_trains_and_evaluates_through_lerobots_clis_with_no_extra_flags(
    tiny_demos, arm_env, tmp_path
):
    """`lerobot-train --policy.type=advae_diffusion` then `lerobot-eval --policy.path=...`: the relation head in
    front of LeRobot's Diffusion Policy, found by its plugin distribution; the outcomes are evaluate_policy's."""
    from advae_hub.models import ADVAE
    from advae_hub.policies.evaluation import PolicyEvalConfig, evaluate_policy

    torch.manual_seed(0)
    encoder = ADVAE(hidden_dims=(8, 8, 16, 16, 16), latent_dim=16).eval().save_pretrained(tmp_path / "encoder")
    flags = ["--policy.type=advae_diffusion", f"--policy.encoder={encoder}", "--policy.down_dims=[16,32]"]
    flags += ["--policy.horizon=8", "--policy.n_action_steps=4", "--policy.drop_n_last_frames=3"]
    p = _train(flags, tiny_demos, tmp_path / "run", cwd=tmp_path)
    assert "selection_loss" in p.stdout + p.stderr  # the head's loss term reached lerobot's training log
    ckpt = tmp_path / "run" / "checkpoints" / "last" / "pretrained_model"
    assert json.loads((ckpt / "config.json").read_text())["type"] == "advae_diffusion"
    (task,) = _evaluate(ckpt, tmp_path / "eval", tmp_path, n_episodes=2, env_flags=SEEN_C1)["per_task"]
    assert len(task["metrics"]["successes"]) == 2
    cfg = PolicyEvalConfig(condition=1, split="seen", n_layouts=2, max_steps=EPISODE_LENGTH, n_videos=0)
    ours = evaluate_policy(ckpt, cfg, env=arm_env, progress=False)
    assert len(ours["rollouts"]) == 2 and all(1 <= r["selected"] <= 4 for r in ours["rollouts"])
