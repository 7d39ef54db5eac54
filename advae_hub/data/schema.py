"""The stored features of a relation dataset, and the geometry checksum over them."""

from __future__ import annotations

import hashlib

import numpy as np

IMAGE_KEY = "observation.image"
TASK = "tabletop spatial relations around the green reference cube"

# (key, dtype, per-object trailing shape or None for per-scene); N objects per scene, reference first.
# No key may contain "image" besides the image itself: LeRobot validates such stats as image stats.
_PER_OBJECT = [
    ("objects.catalog_id", "int64", ()),
    ("objects.box", "float32", (4,)),
    ("objects.visible_px", "int64", ()),
    ("objects.position", "float32", (3,)),
    ("objects.quaternion", "float32", (4,)),
    ("objects.world_angle_deg", "float32", ()),
    ("objects.world_distance", "float32", ()),
    ("objects.pixel_center", "float32", (2,)),
    ("objects.pixel_angle_deg", "float32", ()),
    ("objects.pixel_distance", "float32", ()),
    ("objects.relation", "int64", ()),
    ("objects.axis", "int64", ()),
]
_PER_SCENE = [
    ("scene.index", "int64", (1,)),
    ("scene.seed", "int64", (1,)),
    ("scene.attempt", "int64", (1,)),
    ("relation.target", "int64", (4,)),
]
GEOMETRY_KEYS = [k for k, _, _ in _PER_OBJECT] + [k for k, _, _ in _PER_SCENE]


def features(n_objects: int, image_size: int) -> dict:
    """LeRobot feature spec. Per-object arrays are flattened to 1-D (N * k,) so every LeRobot version stores
    them as plain lists; ``unflatten`` restores (N, k)."""
    feats = {
        IMAGE_KEY: {"dtype": "image", "shape": (image_size, image_size, 3), "names": ["height", "width", "channels"]}
    }
    for key, dtype, trail in _PER_OBJECT:
        size = n_objects * int(np.prod(trail, dtype=int))
        feats[key] = {"dtype": dtype, "shape": (size,), "names": None}
    for key, dtype, shape in _PER_SCENE:
        feats[key] = {"dtype": dtype, "shape": shape, "names": None}
    return feats


def trailing_shape(key: str) -> tuple[int, ...]:
    for k, _, trail in _PER_OBJECT:
        if k == key:
            return trail
    return ()


def unflatten(key: str, values: np.ndarray, n_objects: int) -> np.ndarray:
    """(scenes, N * k) -> (scenes, N, *k) for per-object keys; per-scene keys unchanged."""
    if key.startswith("objects."):
        return values.reshape(values.shape[0], n_objects, *trailing_shape(key))
    return values


def geometry_checksum(columns: dict[str, np.ndarray]) -> str:
    """sha256 over the geometry columns in a fixed order, in scene order, as little-endian float32/int64.

    Floats are rounded to 1e-4 first (0.1 mm, 1e-4 px, 1e-4 degrees) so the digest is about geometry,
    not about the last bit of a platform's libm.
    """
    order = np.argsort(np.asarray(columns["scene.index"]).reshape(-1), kind="stable")
    h = hashlib.sha256()
    for key in GEOMETRY_KEYS:
        arr = np.asarray(columns[key])[order]
        if arr.dtype.kind == "f":
            arr = np.round(arr.astype(np.float64), 4).astype("<f8")
        else:
            arr = arr.astype("<i8")
        h.update(key.encode())
        h.update(np.ascontiguousarray(arr).tobytes())
    return h.hexdigest()
