"""The studies: the experiments whose reports the project publishes, as library code.

- ``advae_hub.studies.reproduction``: render -> train (every encoder variant, several seeds) -> evaluate, the
  paper's tables in one call (``advae-hub study reproduce``, also ``advae-hub reproduce``; importable as
  ``advae_hub.reproduce`` too).
- ``advae_hub.studies.policy_study``: the relation policy against its bounds and the pixels-only baseline,
  closed loop, by condition and seed (``advae-hub study policy``; ``scripts/policy_study.py`` wraps it).

The studies sit above every other layer of the package (they train, evaluate and roll out) and below the
command line, which only parses their settings (tests/test_layers.py). Nothing is imported here: the
studies pull in torch and LeRobot.
"""
