# The second held-out transfer set: four OBJ meshes around the green reference cube, in shapes no training set of
# advae_hub draws (a torus, a hexagonal prism, a star prism, a plus-sign prism) and in colours the randomised
# family leaves out (orange, white, cyan, purple). It is loadable by name (advae-hub/tabletop-relations-meshes);
# its geometry is pinned in tabletop-relations-meshes.yaml.lock.json beside this file.
name: advae-hub/tabletop-relations-meshes
version: v1.0
description: Held-out meshes (torus, hexagonal prism, star prism, plus-sign prism) in held-out colours around the green cube
n_scenes: 400           # table arrangements
seed: 13                # scene i draws from the stream (seed, i, attempt)
image_size: 128         # square images, pixels (>= 64)
chunk_size: 50          # scenes per atomically written chunk (the unit of resume and sharding)

catalog:                # sizes in metres
  - name: green_cube
    shape: box
    size: [0.02, 0.02, 0.02]      # half extents x, y, z
    color: green
    reference: true
  - name: orange_torus
    shape: mesh
    mesh: meshes/torus.obj        # 2.8 units across: 4.5 cm
    size: [0.016]                 # metres per OBJ unit
    color: orange
    shape_class: ring
  - name: white_hex_prism
    shape: mesh
    mesh: meshes/hex_prism.obj    # 4 units across, 3 high: 4 x 3 cm
    size: [0.01]
    color: white
    shape_class: prism
  - name: cyan_star
    shape: mesh
    mesh: meshes/star_prism.obj   # 4.8 units across, 1.6 high: 5.3 x 1.8 cm
    size: [0.011]
    color: cyan
    shape_class: star
  - name: purple_plus
    shape: mesh
    mesh: meshes/plus_prism.obj   # 4.4 units across, 1.6 high: 4.8 x 1.8 cm
    size: [0.011]
    color: purple
    shape_class: cross
