"""Training recipes: ``paper`` is Table 1 exactly (meant for a GPU); ``quick`` trains all three models on the
mini dataset within minutes on 2 CPU cores."""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import UnknownNameError


@dataclass(frozen=True)
class TrainRecipe:
    """Optimisation settings.

    Attributes:
        name: recipe name.
        epochs: passes over the pair crops.
        batch_size: pair samples per step (each carries o_i, o_j and p_ij).
        lr: Adam learning rate (generator and adversary).
        gamma: ExponentialLR decay per epoch.
        kld_weight: KL weight of L_VAE.
        adv_weight: lambda of L_GEN = L_VAE - lambda * L_ADV (ADVAE).
        channels_last: NHWC memory format (about 10 % faster convs on CPU).
        precision: ``auto`` (bf16 autocast where the device computes bf16 natively: CPUs with AMX or AVX512-BF16,
            GPUs with bf16; fp32 elsewhere, where emulated bf16 is slower), ``bf16`` or ``fp32``
            (``advae_hub.utils.amp.choose_precision``).
        dataset: default training dataset.
    """

    name: str
    epochs: int
    batch_size: int
    lr: float
    gamma: float = 0.95
    kld_weight: float = 0.00025
    adv_weight: float = 1.0
    channels_last: bool = True
    precision: str = "auto"
    dataset: str = "advae-hub/tabletop-relations-mini"


RECIPES = {
    "paper": TrainRecipe(
        "paper",
        epochs=150,
        batch_size=4,
        lr=3e-4,
        channels_last=False,
        precision="fp32",
        dataset="advae-hub/tabletop-relations-train",
    ),
    "quick": TrainRecipe("quick", epochs=10, batch_size=16, lr=2e-3),
}


def get_recipe(name: str) -> TrainRecipe:
    try:
        return RECIPES[name]
    except KeyError:
        raise UnknownNameError(f"unknown recipe {name!r}; recipes: {sorted(RECIPES)}") from None
