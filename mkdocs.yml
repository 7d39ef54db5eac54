# The docs site: `mkdocs serve` to preview, `mkdocs build --strict` to check (tests/test_docs.py runs it).
# Install with `pip install -e ".[docs]"` (the `dev` extra, which scripts/setup.sh installs, includes it).
site_name: advae_hub
site_description: Relation-aware unsupervised scene representations (VAE, DVAE, ADVAE) for robot learning
docs_dir: docs
strict: true
exclude_docs: |
  _hooks.py
hooks:
  - docs/_hooks.py   # reports/, dataset cards and the changelog join the site; the CLI reference is generated

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
  palette:
    - scheme: default
      primary: teal

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.details

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            heading_level: 3
            members_order: source

validation:
  omitted_files: info
  absolute_links: info
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Installation: installation.md
  - Datasets: datasets.md
  - Dataset files: dataset-files.md
  - Models and the zoo: models.md
  - Training: training.md
  - Evaluation: evaluation.md
  - Policies: policies.md
  - CLI reference: cli.md
  - Scaling out: scaling.md
  - Troubleshooting: troubleshooting.md
  - Development: development.md
  - Python API: api.md
  - Reports:
      - Overview: reports/README.md
      - Reproduction:
          - Overview: reports/reproduction/README.md
          - 2026-12-22 On amd-avx2: reports/reproduction/2026-12-22-amd-avx2/report.md
          - 2026-12-22 On amd-avx2, invariant ADVAE: reports/reproduction/2026-12-22-amd-avx2-invariant/report.md
      - Machine kinds and precision: reports/machine-kinds/README.md
      - Zoo reference build: reports/zoo-reference-build/README.md
      - Evaluation speed: reports/evaluation-speed/README.md
      - Evaluation speed, attacker steps: reports/evaluation-speed/2026-12-24-attacker-steps/README.md
      - Quick encoder on validation scenes: reports/quick-encoder-validation/README.md
      - Identity and invariance:
          - Overview: reports/identity-invariance/README.md
          - 2026-12-21 Validation report: reports/identity-invariance/2026-12-21-validation-report.md
          - 2026-12-22 Counterfactual invariance, validation: reports/identity-invariance/2026-12-22-validation/report.md
          - 2026-12-22 Counterfactual invariance, test split: reports/identity-invariance/2026-12-22-test/report.md
      - Identity selection: reports/identity-selection/README.md
      - New object set end to end: reports/novel-shapes/README.md
      - Expert grasps and episode datasets: reports/expert-grasps/README.md
      - Policy study:
          - Overview: reports/policy-study/README.md
          - 2026-12-13 What made it grasp: reports/policy-study/2026-12-13-what-made-it-grasp.md
          - 2026-12-14 First study: reports/policy-study/2026-12-14-first-study-16-layouts.md
          - 2026-12-15 v1.1, 3000 steps: reports/policy-study/2026-12-15-v1.1-3000-steps.md
          - 2026-12-15 v1.2, 6000 steps: reports/policy-study/2026-12-15-v1.2-6000-steps.md
          - 2026-12-15 v1.3: reports/policy-study/2026-12-15-v1.3.md
          - 2026-12-21 Validation, action space: reports/policy-study/2026-12-21-validation-action-space/README.md
          - 2026-12-21 Validation, the study's output: reports/policy-study/2026-12-21-validation-action-space/results.md
          - 2026-12-23 v1.4: reports/policy-study/2026-12-23-v1.4/README.md
          - 2026-12-23 v1.4, the study's output: reports/policy-study/2026-12-23-v1.4/results.md
          - 2026-12-24 Validation, holding demos: reports/policy-study/2026-12-24-holding-demos-validation/README.md
          - 2026-12-24 Validation, holding demos, the study's output: reports/policy-study/2026-12-24-holding-demos-validation/results.md
          - 2026-12-24 v1.5: reports/policy-study/2026-12-24-v1.5/README.md
          - 2026-12-24 v1.5, the study's output: reports/policy-study/2026-12-24-v1.5/results.md
          - 2026-12-24 Validation, head refitted on labelled scenes: reports/policy-study/2026-12-24-head-scenes-validation/README.md
          - 2026-12-24 v1.6: reports/policy-study/2026-12-24-v1.6/README.md
          - 2026-12-24 v1.6, the study's output: reports/policy-study/2026-12-24-v1.6/results.md
          - 2026-12-24 v1.7: reports/policy-study/2026-12-24-v1.7/README.md
          - 2026-12-24 v1.7, the study's output: reports/policy-study/2026-12-24-v1.7/results.md
          - 2026-12-24 v1.8: reports/policy-study/2026-12-24-v1.8/README.md
          - 2026-12-24 v1.8, the study's output: reports/policy-study/2026-12-24-v1.8/results.md
          - 2026-12-24 v1.9: reports/policy-study/2026-12-24-v1.9/README.md
          - 2026-12-24 v1.9, the study's output: reports/policy-study/2026-12-24-v1.9/results.md
      - Benchmarks:
          - Overview: reports/benchmarks/README.md
          - Rendering: reports/benchmarks/rendering.md
          - Training: reports/benchmarks/training.md
          - Policy training: reports/benchmarks/policy-training.md
      - Test suite: reports/test-suite/README.md
  - Dataset cards:
      - tabletop-relations: dataset_cards/tabletop-relations.md
      - tabletop-relations-mini: dataset_cards/tabletop-relations-mini.md
      - tabletop-relations-novel: dataset_cards/tabletop-relations-novel.md
      - tabletop-relations-val: dataset_cards/tabletop-relations-val.md
      - tabletop-relations-train: dataset_cards/tabletop-relations-train.md
      - tabletop-relations-random: dataset_cards/tabletop-relations-random.md
      - tabletop-relations-random-recolor: dataset_cards/tabletop-relations-random-recolor.md
      - tabletop-relations-meshes: dataset_cards/tabletop-relations-meshes.md
  - Changelog: changelog.md
