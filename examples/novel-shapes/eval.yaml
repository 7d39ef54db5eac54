# Held-out arrangements of the same objects as dataset.yaml, for evaluation: an encoder fine-tuned on
# dataset.yaml is evaluated here, never on the scenes it was fine-tuned on (`advae-hub eval` refuses that).
name: my-lab/novel-shapes-eval
version: v1.0
description: Held-out arrangements of the novel-shapes objects, for evaluation
n_scenes: 120           # table arrangements
seed: 71                # scene i draws from the stream (seed, i, attempt)
image_size: 128         # square images, pixels (>= 64)
chunk_size: 40          # scenes per atomically written chunk (the unit of resume and sharding)

catalog:                # sizes in metres
  - name: green_cube
    shape: box
    size: [0.02, 0.02, 0.02]      # half extents x, y, z
    color: green
    reference: true
  - name: orange_torus
    shape: mesh
    mesh: torus.obj               # relative to this file
    size: [0.016]                 # metres per OBJ unit: the 2.8-unit-wide torus is 4.5 cm across
    color: [1.0, 0.55, 0.05, 1.0] # RGBA in [0, 1]
    shape_class: ring
  - name: red_capsule
    shape: capsule
    size: [0.011, 0.018]          # radius, half length of the straight middle; lies along its x axis
    color: red
  - name: blue_cone
    shape: cone
    size: [0.02, 0.025]           # base radius, half height; apex up
    color: blue
  - name: white_sphere
    shape: sphere
    size: [0.02]                  # radius
    color: white

conditions:
  - index: 1
    description: the target is a curved primitive in training and a new shape (torus, cone) in test
    train_objects: [red_capsule, white_sphere]
    test_objects: [orange_torus, blue_cone]
