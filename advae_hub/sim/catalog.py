"""Object catalogs: what can appear on the table.

A catalog is plain data (shapes, sizes in metres, colours) with exactly one reference object, the green
cube in the paper. New object sets for fine-tuning are new catalogs: new colours, primitive shapes, or
OBJ meshes (``advae_hub.data.dataset_file`` reads them from a YAML file).
"""

from __future__ import annotations

import colorsys
import math
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import ConfigError, UnknownNameError
from .meshes import obj_bounds

SHAPES = ("box", "cylinder", "half_sphere", "sphere", "capsule", "cone", "frustum", "mesh")
# How many size values each shape takes, and what they are (metres; mesh: a unitless scale).
SIZE_FIELDS: dict[str, tuple[str, ...]] = {
    "box": ("half_x", "half_y", "half_z"),
    "cylinder": ("radius", "half_height"),
    "half_sphere": ("radius",),
    "sphere": ("radius",),
    "capsule": ("radius", "half_length"),
    "cone": ("radius", "half_height"),
    "frustum": ("radius", "top_radius", "half_height"),
    "mesh": ("scale",),
}


@dataclass(frozen=True)
class ObjectSpec:
    """One object type.

    Attributes:
        name: unique name, e.g. ``"red_cube"``.
        shape: one of ``SHAPES``: ``box``, ``cylinder``, ``half_sphere``, ``sphere``, ``capsule``, ``cone``,
            ``mesh``.
        size: shape parameters in metres (``SIZE_FIELDS``). box: half extents ``(hx, hy, hz)``; cylinder:
            ``(radius, half_height)``, standing on its base; half_sphere (dome up, flat side down) and sphere:
            ``(radius,)``; capsule: ``(radius, half_length)``, lying on the table along the object's x axis
            (SAPIEN's capsule axis; a lying capsule is stable under physics), ``half_length`` the half length
            of its cylindrical middle, so it is ``2 * (half_length + radius)`` long in all; cone:
            ``(radius, half_height)``, base disk on the table, apex up; frustum: a truncated cone, ``(radius,
            top_radius, half_height)`` with ``top_radius < radius``, the wide base on the table; mesh: uniform ``(scale,)``, metres
            per OBJ file unit.
        color: RGBA in [0, 1].
        shape_class: identity label of the shape used for evaluation splits ("boxy", "round").
        color_name: identity label of the colour.
        mesh_path: OBJ file for ``shape="mesh"`` (faces consistently oriented).
        reference: True for the reference object (exactly one per catalog).
    """

    name: str
    shape: str
    size: tuple[float, ...]
    color: tuple[float, float, float, float]
    shape_class: str = ""
    color_name: str = ""
    mesh_path: str | None = None
    reference: bool = False

    def validate(self) -> None:
        if self.shape not in SHAPES:
            raise ConfigError(f"object {self.name!r}: unknown shape {self.shape!r}; use one of {SHAPES}")
        want = len(SIZE_FIELDS[self.shape])
        if len(self.size) != want:
            raise ConfigError(
                f"object {self.name!r}: shape {self.shape!r} takes {want} size values "
                f"({', '.join(SIZE_FIELDS[self.shape])}), got {self.size}"
            )
        if any(not (s > 0 and math.isfinite(s)) for s in self.size):
            raise ConfigError(
                f"object {self.name!r}: sizes must be positive metres, got {self.size} (zero-size object)"
            )
        if len(self.color) != 4 or any(not 0 <= c <= 1 for c in self.color):
            raise ConfigError(f"object {self.name!r}: color must be RGBA in [0, 1], got {self.color}")
        if self.shape == "frustum" and not self.size[1] < self.size[0]:
            raise ConfigError(
                f"object {self.name!r}: a frustum's top_radius must be smaller than its radius, got {self.size}; "
                "use a cylinder for equal radii"
            )
        if self.shape == "mesh":
            if not self.mesh_path or not Path(self.mesh_path).is_file():
                raise ConfigError(f"object {self.name!r}: mesh_path {self.mesh_path!r} is not a file")
            if Path(self.mesh_path).suffix.lower() != ".obj":
                raise ConfigError(f"object {self.name!r}: only .obj meshes are supported, convert {self.mesh_path}")

    def half_extents(self) -> tuple[float, float, float]:
        """Axis-aligned half extents (x, y, z) of the object in its own frame, resting on z = 0 at its base."""
        s = self.size
        if self.shape == "box":
            return (s[0], s[1], s[2])
        if self.shape == "cylinder":
            return (s[0], s[0], s[1])
        if self.shape == "half_sphere":
            return (s[0], s[0], s[0] / 2)
        if self.shape == "sphere":
            return (s[0], s[0], s[0])
        if self.shape == "capsule":  # lying along x
            return (s[1] + s[0], s[0], s[0])
        if self.shape == "cone":
            return (s[0], s[0], s[1])
        if self.shape == "frustum":
            return (s[0], s[0], s[2])
        lo, hi = obj_bounds(self.mesh_path)  # type: ignore[arg-type]
        return tuple(float((high - low) / 2 * s[0]) for low, high in zip(lo, hi))  # type: ignore[return-value]

    def footprint_radius(self) -> float:
        """Radius of a vertical cylinder around the object's centre axis that contains it (any yaw)."""
        hx, hy, _ = self.half_extents()
        return math.hypot(hx, hy)

    def height(self) -> float:
        return 2 * self.half_extents()[2]


@dataclass(frozen=True)
class Catalog:
    """An ordered set of object types with exactly one reference object."""

    name: str
    objects: tuple[ObjectSpec, ...] = field(default_factory=tuple)

    def validate(self) -> None:
        if not self.objects:
            raise ConfigError(f"catalog {self.name!r} is empty; add a reference object and at least one other")
        for o in self.objects:
            o.validate()
        names = [o.name for o in self.objects]
        if len(set(names)) != len(names):
            raise ConfigError(f"catalog {self.name!r}: object names must be unique, got {names}")
        refs = [o.name for o in self.objects if o.reference]
        if len(refs) != 1:
            raise ConfigError(
                f"catalog {self.name!r} has {len(refs)} reference objects ({refs}); mark exactly one ObjectSpec "
                "with reference=True (the paper's green cube)"
            )
        if len(self.objects) < 2:
            raise ConfigError(f"catalog {self.name!r} needs at least one object besides the reference")

    @property
    def reference_index(self) -> int:
        return next(i for i, o in enumerate(self.objects) if o.reference)

    @property
    def others(self) -> list[int]:
        return [i for i, o in enumerate(self.objects) if not o.reference]

    def index(self, name: str) -> int:
        for i, o in enumerate(self.objects):
            if o.name == name:
                return i
        raise UnknownNameError(f"no object {name!r} in catalog {self.name!r}; have {[o.name for o in self.objects]}")


GREEN = (0.1, 0.75, 0.2, 1.0)


def paper_catalog() -> Catalog:
    """The paper's objects (section 4.1): green reference cube, red cube, blue cylinder, yellow
    rectangular prism and pink half-sphere, at PandaGym-like tabletop sizes (4-6 cm)."""
    return Catalog(
        name="paper",
        objects=(
            ObjectSpec("green_cube", "box", (0.02, 0.02, 0.02), GREEN, "boxy", "green", reference=True),
            ObjectSpec("red_cube", "box", (0.02, 0.02, 0.02), (0.85, 0.1, 0.1, 1.0), "boxy", "red"),
            ObjectSpec("blue_cylinder", "cylinder", (0.02, 0.022), (0.1, 0.25, 0.9, 1.0), "round", "blue"),
            ObjectSpec("yellow_prism", "box", (0.032, 0.016, 0.016), (0.95, 0.85, 0.1, 1.0), "boxy", "yellow"),
            ObjectSpec("pink_half_sphere", "half_sphere", (0.026,), (0.95, 0.45, 0.75, 1.0), "round", "pink"),
        ),
    )


def novel_catalog() -> Catalog:
    """A catalog of unseen colours and shapes around the same reference, for fine-tuning recipes."""
    return Catalog(
        name="novel",
        objects=(
            ObjectSpec("green_cube", "box", (0.02, 0.02, 0.02), GREEN, "boxy", "green", reference=True),
            ObjectSpec("orange_sphere", "sphere", (0.02,), (1.0, 0.55, 0.05, 1.0), "round", "orange"),
            ObjectSpec("purple_cylinder", "cylinder", (0.016, 0.03), (0.55, 0.2, 0.8, 1.0), "round", "purple"),
            ObjectSpec("cyan_slab", "box", (0.03, 0.025, 0.01), (0.1, 0.8, 0.85, 1.0), "boxy", "cyan"),
            ObjectSpec("white_cube", "box", (0.017, 0.017, 0.017), (0.92, 0.92, 0.92, 1.0), "boxy", "white"),
        ),
    )


# The procedural family of the randomised training set. Kept out of it, so that the novel set stays unseen:
# spheres (the novel set's round shape), boxes and cylinders within 25 % of a novel object's size in every
# dimension, and the novel colours (orange, purple, cyan; white and greys through the saturation floor). Hues
# near the reference's green are kept out too, so the reference stays the one green object.
RANDOM_SHAPES = ("box", "cylinder", "half_sphere", "capsule", "cone")
# Uniform ranges of each size value (SIZE_FIELDS order, metres): tabletop objects of 2-6 cm, as the paper's.
RANDOM_SIZE_RANGES = {
    "box": ((0.012, 0.03), (0.012, 0.03), (0.01, 0.025)),
    "cylinder": ((0.012, 0.026), (0.012, 0.028)),
    "half_sphere": ((0.018, 0.03),),
    "capsule": ((0.01, 0.016), (0.006, 0.016)),
    "cone": ((0.015, 0.026), (0.015, 0.028)),
}
EXCLUDED_HUES_DEG = {
    "green (reference)": (90.0, 165.0),
    "orange": (18.0, 45.0),
    "cyan": (170.0, 200.0),
    "purple": (262.0, 292.0),
}
_HUE_NAMES = (
    (10, "red"),
    (60, "yellow"),
    (90, "lime"),
    (240, "blue"),
    (262, "indigo"),
    (320, "magenta"),
    (345, "pink"),
    (360, "red"),
)


def _hue_name(hue: float) -> str:
    return next(name for edge, name in _HUE_NAMES if hue < edge)


def _excluded_hue(hue: float) -> bool:
    return any(lo <= hue < hi for lo, hi in EXCLUDED_HUES_DEG.values())


def _saturated_rgba(rng, hue: float) -> tuple[float, float, float, float]:
    """A saturated colour of ``hue`` (degrees): saturation and value drawn from ``rng``, RGB rounded to 4 digits."""
    rgb = colorsys.hsv_to_rgb(hue / 360, float(rng.uniform(0.6, 0.95)), float(rng.uniform(0.55, 0.95)))
    return (*(round(c, 4) for c in rgb), 1.0)


def _near(size: tuple[float, ...], other: tuple[float, ...], rel: float = 0.25) -> bool:
    return len(size) == len(other) and all(abs(a - b) <= rel * b for a, b in zip(sorted(size), sorted(other)))


def random_catalog(n_random: int = 40, seed: int = 2027) -> Catalog:
    """The paper's five objects plus ``n_random`` objects drawn from a procedural family (``RANDOM_SHAPES``
    with random sizes and saturated colours outside ``EXCLUDED_HUES_DEG``), for a training set whose scenes
    each draw their objects from the catalog: an object's identity is then no constant of the data."""
    import numpy as np

    rng = np.random.default_rng(seed)
    novel = [o for o in novel_catalog().objects if not o.reference]
    objects = list(paper_catalog().objects)
    while len(objects) < 5 + n_random:
        shape = RANDOM_SHAPES[int(rng.integers(len(RANDOM_SHAPES)))]
        size = tuple(round(float(rng.uniform(lo, hi)), 4) for lo, hi in RANDOM_SIZE_RANGES[shape])
        if any(o.shape == shape and _near(size, o.size) for o in novel):
            continue
        hue = float(rng.uniform(0, 360))
        if _excluded_hue(hue):
            continue
        color = _saturated_rgba(rng, hue)
        name = f"{_hue_name(hue)}_{shape}_{len(objects):02d}"
        objects.append(
            ObjectSpec(
                name,
                shape,
                size,
                color,
                "boxy" if shape == "box" else "round",
                _hue_name(hue),
            )
        )
    return Catalog(name="random", objects=tuple(objects))


def counterfactual_colors(seed: int, index: int, n: int) -> tuple[tuple[float, float, float, float], ...]:
    """The colours of scene ``index``'s counterfactual render: ``n`` RGBA colours drawn, as the randomised family's
    are, outside ``EXCLUDED_HUES_DEG`` (never the reference's green nor a novel colour), from the stream
    (``seed``, ``index``), so any scene's counterfactual can be rendered again alone."""
    import numpy as np

    rng = np.random.default_rng([seed, index])
    colors = []
    while len(colors) < n:
        hue = float(rng.uniform(0, 360))
        if not _excluded_hue(hue):
            colors.append(_saturated_rgba(rng, hue))
    return tuple(colors)


# The procedural family of the shape-diverse demonstrations: every primitive, the frustum (a generated mesh)
# and random sizes and colours. Each shape rules out the family shapes a policy could learn it from, so a
# condition's unseen objects stay unseen: boxes rule out boxes (the cube and the rectangular prism are both
# boxes), a half-sphere rules out spheres too (from the front camera the dome is a sphere's top half).
SHAPE_FAMILY = ("box", "cylinder", "sphere", "half_sphere", "capsule", "cone", "frustum")
SHAPE_FAMILY_SIZE_RANGES = {
    **RANDOM_SIZE_RANGES,
    "sphere": ((0.014, 0.022),),
    "frustum": ((0.016, 0.026), (0.008, 0.014), (0.012, 0.026)),
}
RULES_OUT = {"box": ("box",), "half_sphere": ("half_sphere", "sphere"), "sphere": ("sphere", "half_sphere")}


def excluded_shapes(unseen: tuple[ObjectSpec, ...]) -> tuple[str, ...]:
    """The family shapes a set of held-out objects rules out (``RULES_OUT``; any other shape rules out itself)."""
    return tuple(sorted({s for o in unseen for s in RULES_OUT.get(o.shape, (o.shape,))}))


def shape_family_catalog(
    exclude: tuple[str, ...] = (), n_family: int = 24, seed: int = 2031, name: str = "shape-family"
) -> Catalog:
    """The paper's five objects plus ``n_family`` objects of ``SHAPE_FAMILY`` minus ``exclude``, the shapes taking
    turns so that each appears about equally often, with random sizes (``SHAPE_FAMILY_SIZE_RANGES``) and
    saturated colours away from the reference's green. A frustum's top radius is drawn below its base radius."""
    import numpy as np

    shapes = [s for s in SHAPE_FAMILY if s not in exclude]
    if not shapes:
        raise ConfigError(f"exclude={exclude} leaves no shape of {SHAPE_FAMILY} in the family")
    rng = np.random.default_rng(seed)
    objects = list(paper_catalog().objects)
    lo_hue, hi_hue = EXCLUDED_HUES_DEG["green (reference)"]
    for k in range(n_family):
        shape = shapes[k % len(shapes)]
        size = tuple(round(float(rng.uniform(lo, hi)), 4) for lo, hi in SHAPE_FAMILY_SIZE_RANGES[shape])
        hue = float(rng.uniform(0, 360 - (hi_hue - lo_hue)))
        hue = hue if hue < lo_hue else hue + (hi_hue - lo_hue)  # uniform outside the reference's greens
        objects.append(
            ObjectSpec(
                f"{_hue_name(hue)}_{shape}_{len(objects):02d}",
                shape,
                size,
                _saturated_rgba(rng, hue),
                "boxy" if shape == "box" else "round",
                _hue_name(hue),
            )
        )
    return Catalog(name=name, objects=tuple(objects))


CATALOGS = {"paper": paper_catalog, "novel": novel_catalog, "random": random_catalog}


def get_catalog(name: str) -> Catalog:
    try:
        return CATALOGS[name]()
    except KeyError:
        raise UnknownNameError(f"unknown catalog {name!r}; built-in catalogs: {sorted(CATALOGS)}") from None
