"""``advae_act``'s modes: ``object_selection`` (head, oracle, none: the pixels-only baseline) and ``pair_features``
(encoder_embedding, box_displacement). Configs and policies saved with the fields and values these replaced
(``use_relation_embeddings``, ``selection``, ``pair_features=embedding|displacement``) load into the same mode
with a FutureWarning, as do the old flags; a deprecated field that contradicts ``object_selection`` is refused.
Tiny policies built by hand: no dataset, no training, no encoder."""

import json
import warnings
from dataclasses import replace

import draccus
import pytest
import torch
from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import FeatureType, PolicyFeature

from advae_hub.errors import ConfigError
from advae_hub.policies.advae_act import ADVAEACTConfig, ADVAEACTPolicy
from advae_hub.policies.evaluation import PolicyEvalConfig

TINY_ACT = {"dim_model": 32, "dim_feedforward": 64, "n_heads": 2, "device": "cpu"}
FEATURES = {
    "input_features": {
        "observation.images.front": PolicyFeature(FeatureType.VISUAL, (3, 128, 128)),
        "observation.state": PolicyFeature(FeatureType.STATE, (9,)),
        "observation.boxes": PolicyFeature(FeatureType.STATE, (20,)),  # as dataset_to_policy_features types it
    },
    "output_features": {"action": PolicyFeature(FeatureType.ACTION, (8,))},
}


def _write_config(folder, **fields):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "config.json").write_text(json.dumps({"type": "advae_act", "device": "cpu", **fields}))
    return folder


def _batch() -> dict:
    g = torch.Generator().manual_seed(0)
    corner = torch.randint(0, 100, (1, 5, 2), generator=g).float()
    return {
        "observation.images.front": torch.rand(1, 3, 128, 128, generator=g),
        "observation.state": torch.randn(1, 9, generator=g),
        "observation.boxes": torch.cat([corner, corner + 20], -1).reshape(1, 20),
        "observation.target_index": torch.tensor([[2]]),
        "task": "pick the object to the left of the green cube",
    }


OLD_CONFIGS = [  # what config.json of a policy saved before the rename said -> (object_selection, pair_features)
    (
        {"use_relation_embeddings": True, "selection": "head", "pair_features": "embedding"},
        ("head", "encoder_embedding"),
    ),
    (
        {"use_relation_embeddings": True, "selection": "oracle", "pair_features": "embedding"},
        ("oracle", "encoder_embedding"),
    ),
    (
        {"use_relation_embeddings": True, "selection": "head", "pair_features": "displacement"},
        ("head", "box_displacement"),
    ),
    (
        {"use_relation_embeddings": True, "selection": "oracle", "pair_features": "displacement"},
        ("oracle", "box_displacement"),
    ),
    (
        {"use_relation_embeddings": False, "selection": "head", "pair_features": "embedding"},
        ("none", "encoder_embedding"),
    ),
    # the pixels-only baseline ignored selection: it still does
    (
        {"use_relation_embeddings": False, "selection": "oracle", "pair_features": "embedding"},
        ("none", "encoder_embedding"),
    ),
]


@pytest.mark.parametrize(("old", "mode"), OLD_CONFIGS)
def test_a_config_json_with_the_old_keys_loads_into_its_mode(old, mode, tmp_path):
    folder = _write_config(tmp_path / "old", **old)
    with pytest.warns(FutureWarning) as caught:
        cfg = PreTrainedConfig.from_pretrained(folder)
    messages = [str(w.message) for w in caught]
    assert any(f"is deprecated: use object_selection={mode[0]} " in m for m in messages), messages
    assert isinstance(cfg, ADVAEACTConfig) and (cfg.object_selection, cfg.pair_features) == mode
    assert cfg.use_relation_embeddings is None and cfg.selection is None  # read, then cleared
    if old["pair_features"] == "displacement":
        assert any("use pair_features='box_displacement'" in m for m in messages)


def test_a_config_json_with_the_current_keys_loads_without_a_warning(tmp_path):
    folder = _write_config(tmp_path / "new", object_selection="oracle", pair_features="box_displacement")
    with warnings.catch_warnings():
        warnings.simplefilter("error", FutureWarning)
        cfg = PreTrainedConfig.from_pretrained(folder)
    assert (cfg.object_selection, cfg.pair_features) == ("oracle", "box_displacement")


@pytest.mark.parametrize(
    ("mode", "old"),
    [
        (
            {"object_selection": "head", "pair_features": "box_displacement"},
            {"selection": "head", "pair_features": "displacement"},
        ),
        (
            {"object_selection": "oracle", "pair_features": "box_displacement"},
            {"selection": "oracle", "pair_features": "displacement"},
        ),
        (
            {"object_selection": "none"},
            {"use_relation_embeddings": False, "selection": "head", "pair_features": "embedding"},
        ),
    ],
)
def test_a_policy_saved_with_the_old_keys_acts_as_before(mode, old, tmp_path):
    torch.manual_seed(0)
    policy = ADVAEACTPolicy(ADVAEACTConfig(encoder=None, **mode, **TINY_ACT, **FEATURES)).eval()
    policy.save_pretrained(tmp_path / "policy")
    saved = json.loads((tmp_path / "policy" / "config.json").read_text())
    # a new config.json carries the current names only
    assert saved["object_selection"] == mode["object_selection"] and not {"selection", "use_relation_embeddings"} & set(
        saved
    )
    for name in ("object_selection", "pair_features"):
        saved.pop(name)
    (tmp_path / "policy" / "config.json").write_text(json.dumps(saved | {"use_relation_embeddings": True} | old))
    with pytest.warns(FutureWarning, match="deprecated"):
        again = ADVAEACTPolicy.from_pretrained(tmp_path / "policy").eval()
    assert (again.config.object_selection, again.config.pair_features) == (
        mode["object_selection"],
        mode.get("pair_features", "encoder_embedding"),
    )
    assert hasattr(again, "selection_head") == (mode["object_selection"] == "head")
    state = policy.state_dict()
    assert again.state_dict().keys() == state.keys()
    assert all(torch.equal(v, state[k]) for k, v in again.state_dict().items())
    assert torch.equal(again.predict_action_chunk(_batch()), policy.predict_action_chunk(_batch()))


def test_the_old_flags_still_work_on_the_command_line(tmp_path):
    with pytest.warns(FutureWarning, match=r"use_relation_embeddings=false is deprecated: use object_selection=none"):
        cfg = draccus.parse(ADVAEACTConfig, args=["--use_relation_embeddings=false", "--device=cpu"])
    assert cfg.object_selection == "none"
    with pytest.warns(FutureWarning) as caught:
        cfg = draccus.parse(ADVAEACTConfig, args=["--selection=oracle", "--pair_features=displacement", "--device=cpu"])
    assert (cfg.object_selection, cfg.pair_features) == ("oracle", "box_displacement")
    assert {str(w.message) for w in caught} == {
        "advae_act's selection=oracle is deprecated: use object_selection=oracle (one of head/oracle/none; none is "
        "the pixels-only baseline)",
        "advae_act's pair_features='displacement' is deprecated: use pair_features='box_displacement'",
    }
    # a current flag over a config.json saved with the old keys (lerobot-eval --policy.path=... --policy.X=...)
    old = _write_config(tmp_path / "old", use_relation_embeddings=True, selection="head", pair_features="embedding")
    with pytest.warns(FutureWarning):
        cfg = PreTrainedConfig.from_pretrained(old, cli_overrides=["--object_selection=oracle"])
    assert cfg.object_selection == "oracle"
    # re-building a read config warns no more (dataclasses.replace, draccus round trips)
    with warnings.catch_warnings():
        warnings.simplefilter("error", FutureWarning)
        assert replace(cfg, n_objects=5).object_selection == "oracle"


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (
            {"object_selection": "oracle", "use_relation_embeddings": False},
            "object_selection=oracle and the deprecated use_relation_embeddings=false, which means "
            "object_selection=none: give object_selection alone, without use_relation_embeddings",
        ),
        (
            {"object_selection": "none", "selection": "oracle"},
            "object_selection=none and the deprecated selection=oracle, which means object_selection=oracle: "
            "give object_selection alone, without selection",
        ),
        (
            {"object_selection": "none", "use_relation_embeddings": True},
            "object_selection=none \\(the pixels-only baseline\\) and the deprecated use_relation_embeddings=true "
            "\\(the relation pathway\\): give object_selection alone",
        ),
        ({"selection": "random"}, "selection \\(deprecated: use object_selection\\) must be head or oracle"),
        ({"object_selection": "pixels"}, "object_selection must be one of \\('head', 'oracle', 'none'\\)"),
        ({"pair_features": "boxes"}, "pair_features must be one of \\('encoder_embedding', 'box_displacement'\\)"),
        ({"encoder": None}, "pair_features='encoder_embedding' needs `encoder`.*object_selection='none'"),
    ],
)
def test_a_contradictory_or_unknown_mode_names_the_fix(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        ADVAEACTConfig(**kwargs, device="cpu")


def test_a_saved_pixels_policy_cannot_be_told_to_select(tmp_path):
    old = _write_config(tmp_path / "old", use_relation_embeddings=False, selection="head", pair_features="embedding")
    with (
        pytest.raises(Exception) as e,
        warnings.catch_warnings(),
    ):  # draccus wraps the config's error: it is the cause LeRobot's CLI prints
        warnings.simplefilter("ignore", FutureWarning)
        PreTrainedConfig.from_pretrained(old, cli_overrides=["--object_selection=oracle"])
    error = e.value if isinstance(e.value, ConfigError) else e.value.__cause__
    assert isinstance(error, ConfigError) and "which means object_selection=none: give object_selection alone" in str(
        error
    )


def test_eval_object_selection_reads_the_old_name():
    with pytest.warns(FutureWarning, match="selection=oracle is deprecated: use object_selection=oracle"):
        cfg = PolicyEvalConfig(selection="oracle")
    assert (cfg.object_selection, cfg.selection) == ("oracle", None)
    with warnings.catch_warnings():
        warnings.simplefilter("error", FutureWarning)
        assert replace(cfg, split="seen").object_selection == "oracle"
    with pytest.raises(ConfigError, match="object_selection=head and the deprecated selection=oracle"):
        PolicyEvalConfig(selection="oracle", object_selection="head")


def test_a_training_run_checkpointed_with_the_old_keys_resumes_in_their_spelling(tmp_path):
    from advae_hub.policies.training import checkpointed_policy_settings
    from advae_hub.train.checkpoint import FORMAT, STATE

    class Run:  # TrainingRun's newest checkpoint
        def __init__(self, ckpt):
            self.ckpt = ckpt

        def latest(self):
            return self.ckpt

    encoded = draccus.encode(ADVAEACTConfig(object_selection="oracle", pair_features="box_displacement", device="cpu"))
    new = checkpointed_policy_settings(encoded)
    assert (new["object_selection"], new["pair_features"]) == ("oracle", "box_displacement")
    assert not {"selection", "use_relation_embeddings", "device"} & set(new)
    assert checkpointed_policy_settings(encoded, Run(None)) == new  # nothing to resume
    old = {k: v for k, v in new.items() if k != "object_selection"}
    old |= {"use_relation_embeddings": True, "selection": "oracle", "pair_features": "displacement"}
    (tmp_path / STATE).write_text(json.dumps({"format": FORMAT, "settings": {"policy": old}}))
    assert checkpointed_policy_settings(encoded, Run(tmp_path)) == old
