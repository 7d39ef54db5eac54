"""Benchmark: scene -> render -> boxes -> crops, SAPIEN (ours) vs PyBullet's TinyRenderer (what PandaGym
uses), on the same layouts in the same run; then peak memory of a full dataset render at two sizes, and a
dataset write with LeRobot's own helpers against ``advae_hub.utils.lerobot_io``'s, side by side.

    .venv/bin/pip install -e ".[bench]"   # pybullet
    .venv/bin/python benchmarks/bench_render.py [--scenes 300] [--sizes 200 800]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

import numpy as np
import torch
from torchvision.ops import masks_to_boxes

from advae_hub.data.crops import rendered_crops, scene_crops
from advae_hub.data.registry import get_dataset_entry
from advae_hub.sim.layout import SceneConfig, sample_layout, scene_rng
from advae_hub.sim.meshes import cached_mesh, half_sphere_obj
from advae_hub.sim.renderer import SceneRenderer


class PyBulletPipeline:
    """The same scene with PyBullet's TinyRenderer (CPU), camera and objects matched to ours."""

    def __init__(self, cfg: SceneConfig):
        import pybullet as p

        self.p, self.cfg = p, cfg
        self.cid = p.connect(p.DIRECT)
        table = p.createVisualShape(p.GEOM_BOX, halfExtents=[0.4, 0.5, 0.02], rgbaColor=[0.78, 0.74, 0.68, 1])
        p.createMultiBody(0, baseVisualShapeIndex=table, basePosition=[0.05, 0, -0.02])
        self.bodies = []
        for spec in cfg.catalog.objects:
            s = spec.size
            if spec.shape == "box":
                vis = p.createVisualShape(p.GEOM_BOX, halfExtents=list(s), rgbaColor=list(spec.color))
            elif spec.shape == "cylinder":
                vis = p.createVisualShape(p.GEOM_CYLINDER, radius=s[0], length=2 * s[1], rgbaColor=list(spec.color))
            elif spec.shape == "sphere":
                vis = p.createVisualShape(p.GEOM_SPHERE, radius=s[0], rgbaColor=list(spec.color))
            else:
                path = str(cached_mesh("half_sphere", half_sphere_obj()))
                vis = p.createVisualShape(
                    p.GEOM_MESH,
                    fileName=path,
                    meshScale=[s[0]] * 3,
                    rgbaColor=list(spec.color),
                    visualFramePosition=[0, 0, -s[0] / 2],
                )
            self.bodies.append(p.createMultiBody(0, baseVisualShapeIndex=vis, basePosition=[0, 0, -10]))
        cam = cfg.camera
        self.view = p.computeViewMatrix(cam.eye, cam.target, [0, 0, 1])
        self.proj = p.computeProjectionMatrixFOV(cam.fovy_deg, 1.0, cam.near, cam.far)

    def render(self, layout):
        p = self.p
        quats = layout.quaternions()
        used = set(layout.object_ids.tolist())
        for k, oid in enumerate(layout.object_ids):
            w, x, y, z = quats[k]
            p.resetBasePositionAndOrientation(self.bodies[oid], layout.positions[k].tolist(), [x, y, z, w])
        for oid, b in enumerate(self.bodies):
            if oid not in used:
                p.resetBasePositionAndOrientation(b, [0, 0, -10], [0, 0, 0, 1])
        n = self.cfg.image_size
        _, _, rgba, _, seg = p.getCameraImage(n, n, self.view, self.proj, renderer=p.ER_TINY_RENDERER)
        image = np.asarray(rgba, dtype=np.uint8).reshape(n, n, 4)[..., :3]
        seg = np.asarray(seg).reshape(n, n)
        masks = seg[None] == np.asarray([self.bodies[k] for k in layout.object_ids])[:, None, None]
        boxes = masks_to_boxes(torch.from_numpy(masks)).numpy()
        return image, boxes


def _pipeline(render, layouts) -> float:
    """One scene at a time: render, boxes, crops (what a straightforward generator does)."""
    t = time.perf_counter()
    for lay in layouts:
        image, boxes = render(lay)
        img = torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1)[None].float() / 255
        scene_crops(img, torch.as_tensor(boxes, dtype=torch.float32)[None])
    return time.perf_counter() - t


def _pipeline_batched(renderer, layouts, batch: int = 32) -> float:
    """Ours (``advae_hub.data.crops.rendered_crops``): render and box each scene; the crops of ``batch`` scenes
    are cut in one RoIAlign call, in a worker thread while the next batch renders."""
    t = time.perf_counter()
    for _ in rendered_crops(renderer, layouts, batch=batch):
        pass
    return time.perf_counter() - t


def _peak_memory(n_scenes: int) -> dict:
    code = f"""
import dataclasses, json, resource, tempfile, time
from advae_hub.data.registry import get_dataset_entry
from advae_hub.data.writer import render_dataset
r = dataclasses.replace(get_dataset_entry("advae-hub/tabletop-relations").recipe, name="bench/mem", n_scenes={n_scenes})
with tempfile.TemporaryDirectory() as d:
    t = time.perf_counter(); render_dataset(r, root=d + "/ds", progress=False); dt = time.perf_counter() - t
print(json.dumps({{"scenes": {n_scenes}, "seconds": dt, "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}}))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _dataset_write(n_scenes: int, lerobot_helpers: bool) -> float:
    """Seconds to write a rendered dataset of the mini recipe's chunks (render -> LeRobot chunks -> aggregate ->
    verify) in a fresh process, after its first frame; ``lerobot_helpers``: with LeRobot's own ``embed_images`` and
    ``load_episodes`` instead of ``advae_hub.utils.lerobot_io``'s."""
    off = (
        "import contextlib, advae_hub.data.writer as w, advae_hub.utils.chunked as c\n"
        "w.fast_lerobot_writes = c.fast_lerobot_writes = contextlib.nullcontext\n"
        if lerobot_helpers
        else ""
    )
    code = f"""{off}
import dataclasses, tempfile, time
from advae_hub.data.registry import get_dataset_entry
from advae_hub.data.writer import render_dataset
from advae_hub.sim.layout import sample_layout, scene_rng
from advae_hub.sim.renderer import SceneRenderer
r = dataclasses.replace(get_dataset_entry("advae-hub/tabletop-relations-mini").recipe, name="bench/write", n_scenes={n_scenes})
renderer = SceneRenderer(r.scene)
renderer.render(sample_layout(r.scene, scene_rng(0, 0)))  # the first frame compiles the pipelines
with tempfile.TemporaryDirectory() as d:
    t = time.perf_counter(); render_dataset(r, root=d + "/ds", progress=False, renderer=renderer); dt = time.perf_counter() - t
print(dt)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=300)
    ap.add_argument("--sizes", type=int, nargs=2, default=[200, 800])
    ap.add_argument("--write-scenes", type=int, default=240, help="scenes of the dataset-write comparison")
    ap.add_argument("--repeats", type=int, default=2, help="runs of each side of the dataset-write comparison")
    args = ap.parse_args()
    cfg = get_dataset_entry("advae-hub/tabletop-relations").recipe.scene
    layouts = [sample_layout(cfg, scene_rng(0, i)) for i in range(args.scenes)]
    ours = SceneRenderer(cfg)
    pyb = PyBulletPipeline(cfg)
    for lay in layouts[:3]:  # warm-up: SAPIEN compiles its pipelines on the first frame
        ours.render(lay)
        pyb.render(lay)
    sapien_render = lambda lay: (lambda r: (r.image, r.boxes))(ours.render(lay))  # noqa: E731
    t_ours = _pipeline_batched(ours, layouts)
    t_ours_single = _pipeline(sapien_render, layouts)
    t_pyb = _pipeline(pyb.render, layouts)
    print(f"scene -> render -> boxes -> crops, {args.scenes} scenes at {cfg.image_size}px, same layouts:")
    print(
        f"  SAPIEN (advae_hub):       {args.scenes / t_ours:7.1f} scenes/s  ({1000 * t_ours / args.scenes:.1f} ms/scene; crops of 32 scenes per RoIAlign call, cut while the next 32 render)"
    )
    print(
        f"  SAPIEN, one at a time:    {args.scenes / t_ours_single:7.1f} scenes/s  ({1000 * t_ours_single / args.scenes:.1f} ms/scene)"
    )
    print(
        f"  PyBullet TinyRenderer:    {args.scenes / t_pyb:7.1f} scenes/s  ({1000 * t_pyb / args.scenes:.1f} ms/scene)"
    )
    print(f"  ratio SAPIEN / PyBullet:  {t_pyb / t_ours:7.2f}x  (target >= 3x)")
    print("full dataset render (render -> LeRobot chunks -> aggregate -> verify), fresh process each:")
    rows = [_peak_memory(n) for n in args.sizes]
    for r in rows:
        print(f"  {r['scenes']:5d} scenes: {r['seconds']:6.1f} s, peak RSS {r['peak_rss_mb']:7.1f} MB")
    mem_ratio = rows[1]["peak_rss_mb"] / rows[0]["peak_rss_mb"]
    print(f"  peak memory ratio {rows[1]['scenes']}/{rows[0]['scenes']} scenes: {mem_ratio:.2f} (flat = 1.0)")
    n = args.write_scenes
    print(f"dataset write, {n} scenes in chunks of 40, fresh process each, alternating, best of {args.repeats}:")
    times = {True: [], False: []}
    for _ in range(args.repeats):
        for lerobot_helpers in (True, False):
            times[lerobot_helpers].append(_dataset_write(n, lerobot_helpers))
    t_lerobot, t_fast = min(times[True]), min(times[False])
    print(f"  LeRobot's embed_images / load_episodes: {t_lerobot:6.1f} s  ({1000 * t_lerobot / n:.1f} ms/scene)")
    print(f"  advae_hub.utils.lerobot_io:             {t_fast:6.1f} s  ({1000 * t_fast / n:.1f} ms/scene)")
    print(f"RATIO render_vs_tinyrenderer {t_pyb / t_ours:.3f} target 3")
    print(f"RATIO render_peak_memory_growth {mem_ratio:.3f} target 1")
    print(f"RATIO dataset_write_vs_lerobot_helpers {t_lerobot / t_fast:.3f} target 1")


if __name__ == "__main__":
    main()
