"""The selection head refitted on labelled arm-camera scenes: labels, what changes in the policy, that it learns."""

import json

import numpy as np
import pytest
import torch

from advae_hub.errors import ConfigError
from advae_hub.policies.advae_act import ADVAEACTConfig
from advae_hub.policies.evaluation import observation_batch
from advae_hub.policies.selection_fit import (
    HEAD_FIT_FILE,
    SelectionFitConfig,
    fit_selection_head,
    labelled_scenes,
    refit_selection_head,
)
from advae_hub.policies.training import load_policy, train_policy
from advae_hub.robot.episodes import task_string
from advae_hub.sim.layout import RELATIONS, compute_relations, sample_layout, scene_rng

pytestmark = pytest.mark.slow

# box displacements: the head's inputs need no encoder, so what it learns shows in a few hundred scenes
FIT = SelectionFitConfig(scenes=160, frames_per_episode=2, epochs=40, scene_seed=7100)


@pytest.fixture(scope="module")
def displacement_policy(pick_mini, tmp_path_factory):
    cfg = ADVAEACTConfig(encoder=None, pair_features="box_displacement", dim_model=32, dim_feedforward=64, n_heads=2)
    return train_policy(pick_mini, cfg, tmp_path_factory.mktemp("pol") / "disp", steps=2, batch_size=4, progress=False)


def _accuracy(policy, pre, env, seed: int, n: int = 60) -> float:
    """The head's picks on ``n`` fresh layouts, every relation, against the geometric ground truth."""
    hits = total = 0
    for k in range(n):
        layout = sample_layout(env.cfg.scene, scene_rng(seed, k))
        obs = env.reset(layout)
        truth = compute_relations(env.cfg.scene, layout).target
        for r, relation in enumerate(RELATIONS):
            policy.reset()
            pick = int(policy.select_object(pre(observation_batch(obs, task_string(relation))))[0])
            hits, total = hits + (pick == truth[r]), total + 1
    return hits / total


def test_scenes_carry_the_geometric_label_of_every_relation(displacement_policy, pick_mini, arm_env):
    policy, pre, _ = load_policy(displacement_policy)
    cfg = SelectionFitConfig(scenes=6, scene_seed=7200)
    feats, targets = labelled_scenes(policy, pre, pick_mini.recipe, cfg, env=arm_env)
    assert feats.shape[0] == targets.shape[0] and 1 <= len(targets) <= 6 and targets.shape[1] == len(RELATIONS)
    scene = pick_mini.recipe.env.scene
    truth = [compute_relations(scene, sample_layout(scene, scene_rng(7200, k))).target - 1 for k in range(6)]
    assert any(np.array_equal(targets[0], t) for t in truth)
    assert ((targets >= 0) & (targets < scene.n_objects - 1)).all()


def test_refitted_head_learns_the_relations_and_leaves_act_alone(displacement_policy, pick_mini, arm_env, tmp_path):
    policy, pre, _ = load_policy(displacement_policy)
    before = _accuracy(policy, pre, arm_env, 7300)
    out = refit_selection_head(displacement_policy, tmp_path / "refit", pick_mini, FIT, env=arm_env)
    refit, pre2, _ = load_policy(out)
    after = _accuracy(refit, pre2, arm_env, 7300)
    # a head trained 2 steps picks near chance (1 in 4); fitted on 160 labelled scenes it reads the geometry
    assert after > 0.75 and after > before + 0.3, (before, after)
    record = json.loads((out / HEAD_FIT_FILE).read_text())
    assert record["scenes"] > 100 and record["from"] == str(displacement_policy)
    # only the head changed: every other weight is the trained policy's, bit for bit
    old, new = policy.state_dict(), refit.state_dict()
    changed = {k for k in old if not torch.equal(old[k], new[k])}
    assert changed and all(k.startswith("selection_head.") for k in changed)
    assert (out / "train_history.json").read_bytes() == (displacement_policy / "train_history.json").read_bytes()


def test_without_scenes_the_head_is_fitted_on_the_demos_alone(displacement_policy, pick_mini, arm_env):
    policy, pre, _ = load_policy(displacement_policy)
    record = fit_selection_head(policy, pre, pick_mini, SelectionFitConfig(scenes=0, epochs=2), env=arm_env)
    assert record["scenes"] == 0 and record["rows"] == record["demo_frames"] > 0


def test_a_policy_trained_on_its_own_picks_is_refused(pick_mini, tmp_path):
    cfg = ADVAEACTConfig(
        encoder=None, pair_features="box_displacement", act_input="soft", dim_model=32, dim_feedforward=64, n_heads=2
    )
    policy, pre, _ = load_policy(train_policy(pick_mini, cfg, tmp_path / "soft", steps=1, batch_size=2, progress=False))
    with pytest.raises(ConfigError, match="act_input='target'"):
        fit_selection_head(policy, pre, pick_mini, FIT)
    with pytest.raises(ConfigError, match="holdout"):
        SelectionFitConfig(holdout=1.0)


def test_refit_head_command(displacement_policy, pick_mini, tmp_path, capsys):
    from advae_hub.cli import main

    out = tmp_path / "cli"
    args = ["refit-head", str(displacement_policy), "--output_dir", str(out), "--episodes", pick_mini.recipe.name]
    assert main(args + ["--episodes_root", str(pick_mini.root), "--fit.scenes", "4", "--fit.epochs", "2"]) == 0
    assert json.loads((out / HEAD_FIT_FILE).read_text())["config"]["scenes"] == 4
    assert "held-out accuracy" in capsys.readouterr().out


def test_a_diffusion_policys_head_is_refitted_and_its_denoiser_left_alone(pick_mini, arm_env, tmp_path):
    from advae_hub.policies.advae_diffusion import ADVAEDiffusionConfig

    small = dict(down_dims=(16, 32), diffusion_step_embed_dim=16, horizon=8, n_action_steps=4, drop_n_last_frames=3)
    cfg = ADVAEDiffusionConfig(encoder=None, pair_features="box_displacement", **small)
    trained = train_policy(pick_mini, cfg, tmp_path / "dp", steps=2, batch_size=4, progress=False)
    policy, pre, _ = load_policy(trained)
    before = _accuracy(policy, pre, arm_env, 7300, n=30)
    out = refit_selection_head(trained, tmp_path / "refit", pick_mini, FIT, env=arm_env)
    refit, pre2, _ = load_policy(out)
    after = _accuracy(refit, pre2, arm_env, 7300, n=30)
    assert after > 0.75 and after > before + 0.3, (before, after)
    old, new = policy.state_dict(), refit.state_dict()
    changed = {k for k in old if not torch.equal(old[k], new[k])}
    assert changed and all(k.startswith("selection_head.") for k in changed)
