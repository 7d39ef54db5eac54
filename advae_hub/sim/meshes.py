"""Meshes that SAPIEN has no primitive for, written once as OBJ files with outward-facing triangles."""

from __future__ import annotations

import hashlib
import math
import os
from pathlib import Path

from ..errors import ConfigError


def half_sphere_obj(rings: int = 12, segments: int = 32) -> str:
    """A closed unit hemisphere (dome over z >= 0, flat disk at z = 0), counter-clockwise faces seen from outside."""
    verts: list[tuple[float, float, float]] = [(0.0, 0.0, 1.0)]  # pole
    for r in range(1, rings + 1):
        theta = (math.pi / 2) * r / rings  # polar angle from the pole
        for s in range(segments):
            phi = 2 * math.pi * s / segments
            verts.append((math.sin(theta) * math.cos(phi), math.sin(theta) * math.sin(phi), math.cos(theta)))
    centre = len(verts)
    verts.append((0.0, 0.0, 0.0))
    faces: list[tuple[int, int, int]] = []

    def ring(r: int, s: int) -> int:
        return 1 + (r - 1) * segments + (s % segments)

    for s in range(segments):
        faces.append((0, ring(1, s), ring(1, s + 1)))
    for r in range(1, rings):
        for s in range(segments):
            a, b, c, d = ring(r, s), ring(r + 1, s), ring(r + 1, s + 1), ring(r, s + 1)
            faces += [(a, b, c), (a, c, d)]
    for s in range(segments):  # the base disk faces down
        faces.append((centre, ring(rings, s + 1), ring(rings, s)))
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in verts]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    return "\n".join(lines) + "\n"


def cone_obj(height: float, segments: int = 48) -> str:
    """A closed cone of radius 1 and the given height: base disk at z = 0, apex at z = ``height``,
    counter-clockwise faces seen from outside. ``segments`` is a multiple of 4 so the base's bounding box is
    exactly [-1, 1] in x and y."""
    if not (height > 0 and math.isfinite(height)):
        raise ValueError(f"cone height must be a positive number, got {height}")
    if segments < 8 or segments % 4:
        raise ValueError(f"cone segments must be a multiple of 4 and >= 8, got {segments}")
    verts: list[tuple[float, float, float]] = [(0.0, 0.0, height)]  # apex
    for s in range(segments):
        phi = 2 * math.pi * s / segments
        verts.append((math.cos(phi), math.sin(phi), 0.0))
    centre = len(verts)
    verts.append((0.0, 0.0, 0.0))

    def rim(s: int) -> int:
        return 1 + (s % segments)

    faces = [(0, rim(s), rim(s + 1)) for s in range(segments)]  # the side, up and out
    faces += [(centre, rim(s + 1), rim(s)) for s in range(segments)]  # the base disk faces down
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in verts]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    return "\n".join(lines) + "\n"


def frustum_obj(top_radius: float, height: float, segments: int = 48) -> str:
    """A closed truncated cone: base disk of radius 1 at z = 0, top disk of radius ``top_radius`` (< 1) at z =
    ``height``, counter-clockwise faces seen from outside; ``segments`` as in ``cone_obj``."""
    if not (0 < top_radius < 1 and height > 0 and math.isfinite(height)):
        raise ValueError(f"a frustum needs 0 < top_radius < 1 and a positive height, got {top_radius}, {height}")
    if segments < 8 or segments % 4:
        raise ValueError(f"frustum segments must be a multiple of 4 and >= 8, got {segments}")
    verts: list[tuple[float, float, float]] = []
    for radius, z in ((1.0, 0.0), (top_radius, height)):
        for s in range(segments):
            phi = 2 * math.pi * s / segments
            verts.append((radius * math.cos(phi), radius * math.sin(phi), z))
    bottom, top = len(verts), len(verts) + 1
    verts += [(0.0, 0.0, 0.0), (0.0, 0.0, height)]

    def lo(s: int) -> int:
        return s % segments

    def hi(s: int) -> int:
        return segments + s % segments

    faces = []
    for s in range(segments):
        faces += [(lo(s), lo(s + 1), hi(s + 1)), (lo(s), hi(s + 1), hi(s))]  # the side, out
        faces += [(bottom, lo(s + 1), lo(s)), (top, hi(s), hi(s + 1))]  # base down, top up
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in verts]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    return "\n".join(lines) + "\n"


def obj_bounds(path: str | os.PathLike) -> tuple[list[float], list[float]]:
    """Axis-aligned bounding box (min xyz, max xyz) of an OBJ file's vertices, in the file's units."""
    verts = []
    for line in Path(path).read_text().splitlines():
        if line.startswith("v "):
            verts.append([float(x) for x in line.split()[1:4]])
    if not verts:
        raise ConfigError(f"mesh {path} has no vertices: is it an OBJ file?")
    lo = [min(v[k] for v in verts) for k in range(3)]
    hi = [max(v[k] for v in verts) for k in range(3)]
    return lo, hi


def cached_mesh(name: str, text: str) -> Path:
    """Write a generated mesh once into the user cache (content-addressed, atomic) and return its path."""
    from ..paths import cache_dir
    from ..utils.io import atomic_write

    digest = hashlib.sha256(text.encode()).hexdigest()[:12]
    path = cache_dir() / "meshes" / f"{name}-{digest}.obj"
    if not path.exists():
        atomic_write(path, text)
    return path
