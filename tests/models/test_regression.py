"""Stored regression artifact: the losses of a few training steps of small ADVAE / DVAE / VAE models on
fixed synthetic crops, float32 on the CPU. A change to the models' arithmetic, parameter initialisation or
the order of random draws moves them; regenerate only for an intended change (and say so in the CHANGELOG):

    .venv/bin/python -m tests.models.test_regression
"""

import json
from pathlib import Path

import pytest
import torch

from advae_hub.models.configuration_advae import ADVAEConfig
from advae_hub.models.modeling_advae import MODEL_CLASSES
from advae_hub.train.trainer import _gen_step

ARTIFACT = Path(__file__).parent / "data" / "training_steps.json"
SMALL = {"image_size": 32, "hidden_dims": [8, 16, 16, 32, 32], "latent_dim": 16}
CASES = {
    "advae-identity-hsic": ("advae", {"identity_weight": 1.0, "independence_weight": 1.0}),
    "advae": ("advae", {}),
    "dvae": ("dvae", {}),
    "vae": ("vae", {}),
}


def training_steps(model_type: str, overrides: dict, steps: int = 3) -> list[dict]:
    """Losses of ``steps`` trainer steps (seed 0 init, noise seed 1, crops from seed 2)."""
    torch.manual_seed(0)
    model = MODEL_CLASSES[model_type](ADVAEConfig(model_type=model_type, **SMALL, **overrides)).train()
    opts = {"gen": torch.optim.Adam(model.generator_parameters(), lr=2e-3)}
    if model_type == "advae":
        opts["adv"] = torch.optim.Adam(model.adversary_parameters(), lr=2e-3)
    g = torch.Generator().manual_seed(2)
    batches = [[torch.rand(8, 3, 32, 32, generator=g) for _ in range(3)] for _ in range(steps)]
    torch.manual_seed(1)
    return [_gen_step(model, b, opts, world=1, step=t) for t, b in enumerate(batches)]


@pytest.mark.parametrize("case", sorted(CASES))
def test_training_steps_match_the_stored_artifact(case):
    stored = json.loads(ARTIFACT.read_text())[case]
    got = training_steps(*CASES[case])
    assert [sorted(s) for s in got] == [sorted(s) for s in stored]
    for step_got, step_stored in zip(got, stored):
        for key, value in step_stored.items():
            assert step_got[key] == pytest.approx(value, rel=1e-5, abs=1e-8), (case, key)


if __name__ == "__main__":
    ARTIFACT.parent.mkdir(exist_ok=True)
    ARTIFACT.write_text(json.dumps({name: training_steps(*args) for name, args in CASES.items()}, indent=1) + "\n")
    print(f"wrote {ARTIFACT}")
