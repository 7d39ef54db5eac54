import torch

from advae_hub.data.crops import CropConfig, pair_boxes, scene_crops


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
