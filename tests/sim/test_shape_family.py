import numpy as np
import pytest

from advae_hub.data.splits import PAPER_CONDITIONS
from advae_hub.errors import ConfigError
from advae_hub.sim.camera import CameraConfig
from advae_hub.sim.catalog import (
    SHAPE_FAMILY,
    ObjectSpec,
    excluded_shapes,
    paper_catalog,
    shape_family_catalog,
)
from advae_hub.sim.meshes import frustum_obj
from tests.sim.test_shapes import closed_and_outward


def test_frustum_mesh_is_closed_outward_with_its_radii():
    v, vol = closed_and_outward(frustum_obj(0.5, 2.0, segments=48))
    np.testing.assert_allclose(v.min(0), [-1, -1, 0], atol=1e-6)
    np.testing.assert_allclose(v.max(0), [1, 1, 2.0], atol=1e-6)
    assert vol == pytest.approx(np.pi * 2.0 / 3 * (1 + 0.5 + 0.25), rel=0.01)
    with pytest.raises(ValueError, match="top_radius"):
        frustum_obj(1.2, 1.0)
    with pytest.raises(ConfigError, match="top_radius must be smaller"):
        ObjectSpec("f", "frustum", (0.02, 0.03, 0.02), (1, 0, 0, 1)).validate()


def _unseen(condition):
    paper = paper_catalog()
    return tuple(paper.objects[paper.index(n)] for n in PAPER_CONDITIONS[condition].test_objects)


def test_each_conditions_family_leaves_out_its_unseen_shapes():
    # condition 1 holds out the two boxes, condition 2 a box and the half-sphere (a dome: spheres go too)
    assert excluded_shapes(_unseen(1)) == ("box",)
    assert excluded_shapes(_unseen(2)) == ("box", "half_sphere", "sphere")
    for condition in (1, 2):
        exclude = excluded_shapes(_unseen(condition))
        cat = shape_family_catalog(exclude, n_family=24)
        cat.validate()
        family = cat.objects[5:]
        assert len(family) == 24 and not {o.shape for o in family} & set(exclude)
        assert {o.shape for o in family} == set(SHAPE_FAMILY) - set(exclude)  # every other shape appears
        assert cat.objects[:5] == paper_catalog().objects  # catalog ids 0-4 stay the paper's objects
        assert len({o.name for o in family}) == 24 and all(o.color[:3] != (0.1, 0.75, 0.2) for o in family)
    assert shape_family_catalog(("box",), seed=1) != shape_family_catalog(("box",), seed=2)
    with pytest.raises(ConfigError, match="leaves no shape"):
        shape_family_catalog(SHAPE_FAMILY)


def test_unproject_inverts_project_on_a_plane():
    cam = CameraConfig()
    pts = np.array([[0.05, -0.1, 0.02], [0.1, 0.12, 0.02], [-0.08, 0.0, 0.02]])
    np.testing.assert_allclose(cam.unproject_to_plane(cam.project(pts, 128), 128, 0.02), pts, atol=1e-9)
    with pytest.raises(ValueError, match="does not meet the plane"):
        cam.unproject_to_plane(np.array([64.0, -500.0]), 128, 0.0)  # far above the horizon
