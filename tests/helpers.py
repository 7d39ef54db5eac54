"""Small recipes shared by tests and the subprocess they kill."""

import dataclasses

from advae_hub.data.registry import DatasetRecipe, get_dataset_entry

MINI = "advae-hub/tabletop-relations-mini"


def tiny_recipe(n_scenes: int = 12, chunk_size: int = 4, seed: int = 5) -> DatasetRecipe:
    base = get_dataset_entry(MINI).recipe
    return dataclasses.replace(base, name="advae-hub/test-tiny", n_scenes=n_scenes, chunk_size=chunk_size, seed=seed)


def free_port() -> int:
    """A TCP port nobody listens on now (the OS picks it), for multi-process tests that run side by side."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# An 8-vertex box whose bounding box is far from the file's origin (x in [2, 3]); outward, counter-clockwise faces.
_BOX_FACES = (
    (1, 3, 2),
    (1, 4, 3),
    (5, 6, 7),
    (5, 7, 8),
    (1, 2, 6),
    (1, 6, 5),
    (4, 8, 7),
    (4, 7, 3),
    (1, 5, 8),
    (1, 8, 4),
    (2, 3, 7),
    (2, 7, 6),
)
OFF_CENTRE_BOX = ((2.0, 1.0, 0.0), (3.0, 1.5, 0.75))  # (min xyz, max xyz) in the file's units


def off_centre_box_catalog(folder, scale: float = 0.04):
    """A user catalog: the paper's reference cube and an OBJ box off its file's origin, ``scale`` metres per unit."""
    from advae_hub.sim.catalog import Catalog, ObjectSpec, paper_catalog

    (x0, y0, z0), (x1, y1, z1) = OFF_CENTRE_BOX
    corners = [
        (x0, y0, z0),
        (x1, y0, z0),
        (x1, y1, z0),
        (x0, y1, z0),
        (x0, y0, z1),
        (x1, y0, z1),
        (x1, y1, z1),
        (x0, y1, z1),
    ]
    path = folder / "off_centre_box.obj"
    path.write_text(
        "".join(f"v {x} {y} {z}\n" for x, y, z in corners) + "".join(f"f {a} {b} {c}\n" for a, b, c in _BOX_FACES)
    )
    paper = paper_catalog()
    box = ObjectSpec("orange_box", "mesh", (scale,), (1.0, 0.55, 0.05, 1.0), "boxy", "orange", mesh_path=str(path))
    return Catalog(
        "user-mesh", (paper.objects[paper.reference_index], box, paper.objects[paper.index("pink_half_sphere")])
    )


def shapes_catalog():
    """The reference cube with a red capsule (lying along x) and a blue cone (apex up)."""
    from advae_hub.sim.catalog import GREEN, Catalog, ObjectSpec

    return Catalog(
        "shapes",
        (
            ObjectSpec("green_cube", "box", (0.02, 0.02, 0.02), GREEN, "boxy", "green", reference=True),
            ObjectSpec("red_capsule", "capsule", (0.012, 0.02), (0.9, 0.1, 0.1, 1.0), "round", "red"),
            ObjectSpec("blue_cone", "cone", (0.022, 0.025), (0.1, 0.2, 0.95, 1.0), "round", "blue"),
        ),
    )


def closed_and_outward(obj_text: str):
    """Assert an OBJ text is a closed, consistently oriented triangle mesh; return (vertices, signed volume),
    the volume positive when the faces point out."""
    import numpy as np

    lines = obj_text.splitlines()
    v = np.array([[float(x) for x in line.split()[1:4]] for line in lines if line.startswith("v ")])
    f = np.array([[int(x) - 1 for x in line.split()[1:4]] for line in lines if line.startswith("f ")])
    edges = {}
    for a, b, c in f:
        for e in ((a, b), (b, c), (c, a)):
            edges[e] = edges.get(e, 0) + 1
    assert all(n == 1 for n in edges.values()) and all(edges.get((b, a)) == 1 for (a, b) in edges)
    vol = np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6
    return v, vol
