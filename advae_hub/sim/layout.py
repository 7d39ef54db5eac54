"""Scene specs and the layout sampler of section 4.1, plus the relation geometry used as ground truth.

The reference object lands at a random spot near the table centre; every other object at a random angle
(to the world x-axis) and distance from it, no two within ``min_angle_sep_deg`` of each other as seen from
the reference, without overlaps, fully in view. Everything is a pure function of (config, seed, index).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import ConfigError
from .camera import CameraConfig, yaw_quaternion
from .catalog import Catalog, paper_catalog

RELATIONS = ("left", "right", "top", "bottom")
# Image-plane direction of each relation, degrees counter-clockwise from the image's +u (right) axis.
RELATION_DIRECTION_DEG = {"right": 0.0, "top": 90.0, "left": 180.0, "bottom": -90.0}
AXES = ("left_right", "top_bottom")


@dataclass(frozen=True)
class SceneConfig:
    """Everything that decides what a scene looks like.

    Layout:
        catalog: the object types; the reference is always present.
        objects_per_scene: how many objects (reference included) per scene; None means the whole catalog.
        reference_half_range: the reference's x and y are uniform in +-this around the table centre (m).
        distance_range: distance of each object from the reference, uniform in this range (m).
        min_angle_sep_deg: no two objects within this angle of each other as seen from the reference.
        min_gap: clearance between object footprints (m).
        random_yaw: rotate each object about z at random (the reference too).
        max_attempts: rejection-sampling budget per scene before giving up with an error.
    Camera and image:
        camera: the fixed camera.
        image_size: square image side in pixels (>= 64, the crop size).
        view_margin_px: every object's projected bounding box stays this far inside the image.
    Counterfactual render:
        recolor_seed: render every object but the reference in other colours, drawn per scene from the stream
            (recolor_seed, scene index) by ``catalog.counterfactual_colors``; shapes, poses and so every box
            and mask stay those of the same config without it. None renders the catalog's colours.
    """

    catalog: Catalog = field(default_factory=paper_catalog)
    objects_per_scene: int | None = None
    reference_half_range: float = 0.05
    distance_range: tuple[float, float] = (0.08, 0.17)
    min_angle_sep_deg: float = 30.0
    min_gap: float = 0.012
    random_yaw: bool = True
    max_attempts: int = 2000
    camera: CameraConfig = field(default_factory=CameraConfig)
    image_size: int = 256
    view_margin_px: float = 2.0
    recolor_seed: int | None = None

    @property
    def n_objects(self) -> int:
        return self.objects_per_scene or len(self.catalog.objects)

    def validate(self) -> None:
        """Fail before any rendering, with a message that says what to change."""
        self.catalog.validate()
        n = self.n_objects
        if not 2 <= n <= len(self.catalog.objects):
            raise ConfigError(
                f"objects_per_scene={n} must be between 2 and the catalog size {len(self.catalog.objects)}"
            )
        if not 0 < self.min_angle_sep_deg < 180:
            raise ConfigError(f"min_angle_sep_deg must be in (0, 180), got {self.min_angle_sep_deg}")
        # k directions pairwise >= sep apart need k * sep <= 360; at equality only an exactly even spacing
        # works, which angles drawn at random never hit: the sampler needs k * sep < 360.
        fit = int(math.ceil(360.0 / self.min_angle_sep_deg - 1e-9)) - 1
        if n - 1 > fit:
            raise ConfigError(
                f"{n - 1} objects around the reference cannot be drawn at random angles {self.min_angle_sep_deg} "
                f"degrees apart ((N - 1) * min_angle_sep_deg must stay under 360; at most {fit} objects fit): lower "
                f"objects_per_scene to {fit + 1} or less, or min_angle_sep_deg under {360.0 / (n - 1):.4g}"
            )
        lo, hi = self.distance_range
        if not 0 < lo < hi:
            raise ConfigError(f"distance_range must be 0 < low < high, got {self.distance_range}")
        ref = self.catalog.objects[self.catalog.reference_index]
        nearest = (
            ref.footprint_radius()
            + min(self.catalog.objects[i].footprint_radius() for i in self.catalog.others)
            + self.min_gap
        )
        if hi < nearest:
            raise ConfigError(
                f"distance_range {self.distance_range} ends before {nearest:.4g} m, the closest any object can stand "
                "to the reference (footprint radii plus min_gap) without overlapping it: raise distance_range's high end"
            )
        if self.image_size < 64:
            raise ConfigError(f"image_size={self.image_size} is under 64, the crop size of the paper; use >= 64")
        if self.max_attempts < 1:
            raise ConfigError("max_attempts must be >= 1")
        if self.recolor_seed is not None and (not isinstance(self.recolor_seed, int) or self.recolor_seed < 0):
            raise ConfigError(f"recolor_seed must be a non-negative integer or None, got {self.recolor_seed!r}")


@dataclass(frozen=True)
class Layout:
    """Where each object of one scene stands. Index 0 is always the reference object.

    object_ids index into the catalog; positions are object centres (m); angles are degrees to the world
    x-axis of the vector reference -> object, distances in metres (both 0 for the reference).
    """

    object_ids: np.ndarray  # (N,) int64
    positions: np.ndarray  # (N, 3) float64
    yaws: np.ndarray  # (N,) float64 radians
    world_angle_deg: np.ndarray  # (N,)
    world_distance: np.ndarray  # (N,)

    def quaternions(self) -> np.ndarray:
        return np.stack([yaw_quaternion(y) for y in self.yaws])


class LayoutError(RuntimeError):
    pass


def scene_rng(seed: int, index: int, attempt: int = 0) -> np.random.Generator:
    """One independent stream per (dataset seed, scene index, attempt): any scene can be redone alone."""
    return np.random.default_rng([seed, index, attempt])


def _angles_ok(angles: list[float], new: float, sep: float) -> bool:
    for a in angles:
        d = abs((new - a + 180.0) % 360.0 - 180.0)
        if d < sep:
            return False
    return True


def _in_view(cfg: SceneConfig, center: np.ndarray, half: tuple[float, float, float], yaw: float) -> bool:
    hx, hy, hz = half
    c, s = math.cos(yaw), math.sin(yaw)
    corners = []
    for sx in (-1, 1):
        for sy in (-1, 1):
            for sz in (-1, 1):
                x, y = sx * hx, sy * hy
                corners.append([center[0] + c * x - s * y, center[1] + s * x + c * y, center[2] + sz * hz])
    uv = cfg.camera.project(np.asarray(corners), cfg.image_size)
    m = cfg.view_margin_px
    return bool(np.all(uv >= m) and np.all(uv <= cfg.image_size - m))


def sample_layout(cfg: SceneConfig, rng: np.random.Generator) -> Layout:
    """Rejection-sample one layout. Deterministic given the generator's state."""
    cat = cfg.catalog
    ref = cat.reference_index
    others = np.asarray(cat.others)
    n_other = cfg.n_objects - 1
    for _ in range(cfg.max_attempts):
        chosen = rng.permutation(others)[:n_other] if n_other < len(others) else rng.permutation(others)
        ids = [ref, *[int(i) for i in chosen]]
        specs = [cat.objects[i] for i in ids]
        ref_xy = rng.uniform(-cfg.reference_half_range, cfg.reference_half_range, size=2)
        yaws = rng.uniform(0, 2 * math.pi, size=len(ids)) if cfg.random_yaw else np.zeros(len(ids))
        xy = [ref_xy]
        angles: list[float] = []
        dists: list[float] = []
        ok = True
        for k in range(1, len(ids)):
            placed = False
            for _ in range(64):
                a = float(rng.uniform(0.0, 360.0))
                d = float(rng.uniform(*cfg.distance_range))
                if not _angles_ok(angles, a, cfg.min_angle_sep_deg):
                    continue
                p = ref_xy + d * np.array([math.cos(math.radians(a)), math.sin(math.radians(a))])
                r = specs[k].footprint_radius()
                if any(np.linalg.norm(p - q) < r + specs[m].footprint_radius() + cfg.min_gap for m, q in enumerate(xy)):
                    continue
                xy.append(p)
                angles.append(a)
                dists.append(d)
                placed = True
                break
            if not placed:
                ok = False
                break
        if not ok:
            continue
        positions = np.array([[p[0], p[1], s.half_extents()[2]] for p, s in zip(xy, specs)])
        if not all(_in_view(cfg, positions[k], specs[k].half_extents(), yaws[k]) for k in range(len(ids))):
            continue
        return Layout(
            object_ids=np.asarray(ids, dtype=np.int64),
            positions=positions,
            yaws=np.asarray(yaws, dtype=np.float64),
            world_angle_deg=np.asarray([0.0, *angles]),
            world_distance=np.asarray([0.0, *dists]),
        )
    raise LayoutError(f"no valid layout in {cfg.max_attempts} attempts ({layout_settings(cfg)}): {LAYOUT_FIX}")


LAYOUT_FIX = (
    "lower objects_per_scene or min_angle_sep_deg, widen distance_range, lower min_gap or use smaller "
    "objects (or raise max_attempts)"
)


def layout_settings(cfg: SceneConfig) -> str:
    return (
        f"{cfg.n_objects} objects (the reference + {cfg.n_objects - 1}), min_angle_sep_deg={cfg.min_angle_sep_deg}, "
        f"distance_range={tuple(cfg.distance_range)}, min_gap={cfg.min_gap}, max_attempts={cfg.max_attempts}"
    )


def check_layouts(cfg: SceneConfig, seed: int, indices, label: str = "", progress: bool = False) -> dict[int, Layout]:
    """Sample the first layout of every scene in ``indices`` (numpy only, about 3 ms a scene) so that a config
    whose layouts cannot be drawn fails before any rendering starts or anything is written. Returns the
    layouts by scene index (the first attempt of each, what rendering starts from). Raises ValueError naming
    the first scene without a layout, the settings and what to change."""
    from ..utils.progress import progress_bar

    out = {}
    for index in progress_bar(list(indices), desc="check layouts", unit="scene", leave=False, disable=not progress):
        try:
            out[int(index)] = sample_layout(cfg, scene_rng(seed, int(index), 0))
        except LayoutError:
            raise ConfigError(
                f"{label + ': ' if label else ''}scene {int(index)} has no valid layout in {cfg.max_attempts} attempts "
                f"with {layout_settings(cfg)}; nothing was rendered or written. Change the scene config: {LAYOUT_FIX}"
            ) from None
    return out


@dataclass(frozen=True)
class Relations:
    """Image-plane ground truth relative to the reference (evaluation only; never used for training).

    image_angle_deg: angle of reference -> object centre in the image, counter-clockwise from image right,
        so 90 is straight up. relation: index into RELATIONS of the 90-degree sector the angle falls in
        (right: |a| < 45, top: 45 <= a < 135, left: |a| >= 135, bottom: -135 < a <= -45). axis: index into
        AXES, 1 (top_bottom) when the vertical displacement dominates. target: for each relation, the
        object (index into the scene, never 0) whose direction is closest to that relation's direction.
        Reference entries are -1 / 0.
    """

    image_center: np.ndarray  # (N, 2) u, v
    image_angle_deg: np.ndarray  # (N,)
    image_distance_px: np.ndarray  # (N,)
    relation: np.ndarray  # (N,) int64
    axis: np.ndarray  # (N,) int64
    target: np.ndarray  # (4,) int64, in RELATIONS order


def relation_of_angle(angle_deg: np.ndarray) -> np.ndarray:
    a = (np.asarray(angle_deg) + 180.0) % 360.0 - 180.0
    rel = np.full(a.shape, RELATIONS.index("bottom"), dtype=np.int64)
    rel[np.abs(a) < 45] = RELATIONS.index("right")
    rel[(a >= 45) & (a < 135)] = RELATIONS.index("top")
    rel[np.abs(a) >= 135] = RELATIONS.index("left")
    return rel


def compute_relations(cfg: SceneConfig, layout: Layout) -> Relations:
    uv = cfg.camera.project(layout.positions, cfg.image_size)
    du = uv[:, 0] - uv[0, 0]
    dv = uv[0, 1] - uv[:, 1]  # image rows grow downwards; "top" is positive
    angle = np.degrees(np.arctan2(dv, du))
    dist = np.hypot(du, dv)
    rel = relation_of_angle(angle)
    axis = (np.abs(dv) > np.abs(du)).astype(np.int64)
    rel[0], axis[0], angle[0] = -1, -1, 0.0
    targets = []
    for name in RELATIONS:
        score = np.cos(np.radians(angle[1:] - RELATION_DIRECTION_DEG[name]))
        targets.append(1 + int(np.argmax(score)))
    return Relations(uv, angle, dist, rel, axis, np.asarray(targets, dtype=np.int64))
