# A novel object set around the paper's green reference cube: an OBJ mesh (a torus), a capsule, a cone and a
# white sphere. Render it with
#   advae-hub render examples/novel-shapes/dataset.yaml
# The first render pins its geometry in dataset.yaml.lock.json beside this file; later renders and loads
# verify against it. The fields are described in advae_hub/data/dataset_file.schema.json.
name: my-lab/novel-shapes
version: v1.0
description: A torus mesh, a capsule, a cone and a white sphere around the green reference cube
n_scenes: 80            # table arrangements
seed: 17                # scene i draws from the stream (seed, i, attempt)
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
