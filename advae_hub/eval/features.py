"""Per-pair features: pair embeddings of an encoder, the Displacement baseline and raw pixels.

Every function returns one row per item of a ``RelationPairs`` view (scene-major, ``n_pairs_per_scene``
rows per scene), so ``per_scene`` can fold them into (scenes, objects, features) for relation selection.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from ..errors import ConfigError


@torch.no_grad()
def pair_embeddings(model, pairs, batch_size: int = 256) -> np.ndarray:
    """Posterior-mean pair embeddings e_ij (frozen encoder, eval mode)."""
    model = model.eval()
    out = []
    for start in range(0, len(pairs), batch_size):
        _, _, p_ij = pairs.batch(range(start, min(start + batch_size, len(pairs))))
        out.append(model.embed_pairs(p_ij).float().numpy())
    return np.concatenate(out)


def displacement_features(pairs) -> np.ndarray:
    """Image-space displacement of each object's box centre from the reference's (pixels)."""
    return np.asarray(pairs.labels["displacement"], dtype=np.float32)


def pixel_features(pairs, size: int = 16, batch_size: int = 512) -> np.ndarray:
    """Raw pair-crop pixels, area-downsampled to ``size`` x ``size`` and flattened (the k-NN pixel baseline)."""
    out = []
    for start in range(0, len(pairs), batch_size):
        _, _, p_ij = pairs.batch(range(start, min(start + batch_size, len(pairs))))
        out.append(F.adaptive_avg_pool2d(p_ij, size).flatten(1).numpy())
    return np.concatenate(out)


def per_scene(x: np.ndarray, pairs) -> np.ndarray:
    """(pairs, ...) -> (scenes, objects, ...)."""
    return x.reshape(len(pairs) // pairs.n_pairs_per_scene, pairs.n_pairs_per_scene, *x.shape[1:])


def scene_targets(pairs, relation: str) -> tuple[np.ndarray, np.ndarray]:
    """For each scene: the position (0-based, among the non-reference objects) of the object that best
    satisfies ``relation``, and that object's catalog id."""
    from ..sim.layout import RELATIONS

    if relation not in RELATIONS:
        raise ConfigError(f"unknown relation {relation!r}; choose one of {RELATIONS}")
    is_target = per_scene(np.asarray(pairs.labels["is_target"])[:, RELATIONS.index(relation)], pairs)
    pos = is_target.argmax(1)
    ids = per_scene(np.asarray(pairs.labels["catalog_id"]), pairs)[np.arange(len(pos)), pos]
    return pos, ids
