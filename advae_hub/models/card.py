"""Generated model cards: what the weights are, what they were trained on, what they measured. The YAML
metadata (library, licence, tags, datasets) is added by the Hub mixin (``HubMixin.generate_model_card``)."""

from __future__ import annotations


def model_card(config) -> str:
    metrics = config.metrics or {}
    rows = "\n".join(f"| {k} | {v:.4g} |" if isinstance(v, float) else f"| {k} | {v} |" for k, v in metrics.items())
    ds = f"{config.dataset}@{config.dataset_version}" if config.dataset else "none (random initialisation)"
    return f"""# {config.model_type.upper()} relation encoder

Object encoder f_o and pair encoder f_p ({config.latent_dim}-d latents, convs {list(config.hidden_dims)}, {config.image_size}x{config.image_size}
crops) from "Learning Adversarial Unsupervised Representations for Scenes from Undirected Interaction Data",
implemented by advae_hub.

- model type: `{config.model_type}`
- training recipe: `{config.recipe or 'untrained'}`
- dataset: `{ds}`
- crops (`model.transforms()`): {config.crop.size} px, margin {config.crop.margin_px} px, {'letterboxed' if config.crop.keep_aspect else 'stretched'}
- KLD weight {config.kld_weight}, adversarial weight {config.adv_weight if config.model_type == 'advae' else 'n/a'}

```python
from advae_hub import {config.model_type.upper()}
model = {config.model_type.upper()}.from_pretrained("<this repo or directory>")
e_ij = model.embed_pairs(pair_crops)   # (B, 3, 64, 64) float in [0, 1] -> (B, {config.latent_dim})
```

## Measured metrics

| metric | value |
|---|---|
{rows or '| (none recorded) | |'}
"""
