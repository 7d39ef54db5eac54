import pytest
import torch

from advae_hub.data.crops import CropConfig, crop_boxes, pair_boxes, scene_crops, visible_boxes


def _image_with_box(h=100, w=120, box=(10, 20, 49, 39)):
    img = torch.zeros(1, 3, h, w)
    x1, y1, x2, y2 = box
    img[:, 0, y1 : y2 + 1, x1 : x2 + 1] = 1.0
    return img


def test_crop_shapes_and_value_range():
    img = torch.rand(2, 3, 128, 128)
    boxes = torch.tensor([[[10, 10, 40, 30], [60, 60, 90, 100], [0, 0, 20, 20]]] * 2, dtype=torch.float32)
    o, p = scene_crops(img, boxes, CropConfig(size=64))
    assert o.shape == (2, 3, 3, 64, 64) and p.shape == (2, 2, 3, 64, 64)
    assert o.min() >= 0 and o.max() <= 1


def test_stretch_crop_fills_with_the_object():
    img = _image_with_box()
    boxes = torch.tensor([[[10, 20, 49, 39], [10, 20, 49, 39]]], dtype=torch.float32)
    o, _ = scene_crops(img, boxes, CropConfig(size=32, margin_px=0))
    # bilinear sampling blurs only the outermost pixel ring
    assert torch.allclose(o[0, 0, 0, 1:-1, 1:-1], torch.ones(30, 30), atol=1e-5)
    assert o[0, 0, 1:].abs().max() == 0


def test_keep_aspect_letterboxes():
    img = _image_with_box()  # a 40 x 20 red box
    boxes = torch.tensor([[[10, 20, 49, 39], [10, 20, 49, 39]]], dtype=torch.float32)
    o, _ = scene_crops(img, boxes, CropConfig(size=32, margin_px=0, keep_aspect=True))
    red = o[0, 0, 0]
    assert torch.allclose(red[9:23, 1:-1], torch.ones(14, 30), atol=1e-5)  # the middle half is the box
    assert red[:7].max() == 0 and red[-7:].max() == 0  # zero padding above and below


def test_pair_boxes_are_unions_with_the_reference():
    b = torch.tensor([[0, 0, 10, 10], [5, 20, 30, 25], [-5, 3, 4, 4]], dtype=torch.float32)
    assert pair_boxes(b).tolist() == [[0, 0, 30, 25], [-5, 0, 10, 10]]


def _scene(boxes, h=100, w=120):
    return torch.rand(1, 3, h, w), torch.tensor([boxes], dtype=torch.float32)


@pytest.mark.parametrize(
    "box, match",
    [
        ((49, 39, 10, 20), r"image 0 of the batch, object 1: box \[49.0, 39.0, 10.0, 20.0\] is reversed"),
        ((-1, -1, -1, -1), r"object 1: box \[-1.0, -1.0, -1.0, -1.0\] is the empty-mask marker .*allow_hidden=True"),
        (
            (100, 20, 130, 39),
            r"object 1: box \[100.0, 20.0, 130.0, 39.0\] is not inside the 120x100 image.*\[0, 119\] x \[0, 99\]",
        ),
        ((-5, 20, 30, 39), r"is not inside the 120x100 image"),
        ((10, 90, 30, 100), r"is not inside the 120x100 image"),
    ],
)
def test_bad_boxes_are_refused_naming_scene_object_box_and_image_size(box, match):
    img, boxes = _scene([(10, 20, 49, 39), box, (60, 10, 80, 30)])
    with pytest.raises(ValueError, match=match):
        scene_crops(img, boxes, CropConfig(size=16))


def test_bad_reference_box_names_the_reference_and_the_dataset_scene():
    img, boxes = _scene([(49, 39, 10, 20), (10, 20, 49, 39)])
    with pytest.raises(ValueError, match=r"scene 17, the reference object \(0\): box .* is reversed"):
        scene_crops(img, boxes, CropConfig(size=16), scene_ids=[17])


def test_boxes_touching_the_frame_edges_are_fine():
    img, boxes = _scene([(0, 0, 119, 99), (119, 99, 119, 99)])  # the whole frame, the last pixel
    o, p = scene_crops(img, boxes, CropConfig(size=16))
    assert o.shape == (1, 2, 3, 16, 16) and p.shape == (1, 1, 3, 16, 16)


def test_allow_hidden_gives_zero_crops_and_the_visible_mask():
    img = torch.rand(2, 3, 100, 120) * 0.5 + 0.25  # no zero pixel anywhere
    vis = [(10, 20, 49, 39), (60, 10, 80, 30), (70, 50, 90, 70)]
    boxes = torch.tensor([vis, [vis[0], (-1, -1, -1, -1), vis[2]]], dtype=torch.float32)
    o, p, visible = scene_crops(img, boxes, CropConfig(size=16), allow_hidden=True)
    assert visible.tolist() == [[True, True, True], [True, False, True]]
    assert torch.equal(visible_boxes(boxes), visible)  # the rule the cached-embedding path applies alone
    assert o[1, 1].abs().max() == 0 and p[1, 0].abs().max() == 0  # the hidden object and its pair
    assert o[1, 0].min() > 0 and o[1, 2].min() > 0 and p[1, 1].min() > 0
    # visible objects are cropped exactly as without the option
    o_all, p_all = scene_crops(img[:1], boxes[:1], CropConfig(size=16))
    assert torch.equal(o[0], o_all[0]) and torch.equal(p[0], p_all[0])
    hidden_ref = boxes.clone()
    hidden_ref[0, 0] = -1
    _, p, visible = scene_crops(img, hidden_ref, CropConfig(size=16), allow_hidden=True)
    assert not visible[0, 0] and p[0].abs().max() == 0  # no reference, no pair
    bad = boxes.clone()
    bad[0, 2] = torch.tensor([90.0, 70.0, 70.0, 50.0])
    with pytest.raises(ValueError, match="image 0 of the batch, object 2: .* is reversed"):
        scene_crops(img, bad, CropConfig(size=16), allow_hidden=True)  # only the marker is accepted


@pytest.mark.parametrize(
    "images, err, match",
    [
        (torch.rand(1, 3, 100, 120, dtype=torch.float64), TypeError, r"images are float64.*images\.float\(\)"),
        ((torch.rand(1, 3, 100, 120) * 255).to(torch.uint8), TypeError, r"torch.uint8.*/ 255"),
        (torch.rand(1, 100, 120, 3), ValueError, "channels last"),
    ],
)
def test_bad_images_are_refused(images, err, match):
    boxes = torch.tensor([[(10, 20, 49, 39), (60, 10, 80, 30)]], dtype=torch.float32)
    with pytest.raises(err, match=match):
        scene_crops(images, boxes, CropConfig(size=16))


def test_crop_boxes_refuses_reversed_and_outside_boxes():
    img = torch.rand(1, 3, 100, 120)
    one = torch.zeros(1, dtype=torch.long)
    with pytest.raises(ValueError, match=r"crop box 0 \[50.0, 40.0, 10.0, 20.0\] has zero or negative width"):
        crop_boxes(img, torch.tensor([[50.0, 40.0, 10.0, 20.0]]), one, CropConfig(size=16))  # positive "area"
    with pytest.raises(ValueError, match="reaches outside the 120x100 image"):
        crop_boxes(img, torch.tensor([[100.0, 20.0, 121.0, 40.0]]), one, CropConfig(size=16))
