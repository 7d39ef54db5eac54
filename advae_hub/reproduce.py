"""The reproduction, under its earlier name: ``advae_hub.studies.reproduction`` (``advae-hub reproduce``, or
``advae-hub study reproduce``). Everything public there is importable from here too, so that
``from advae_hub.reproduce import reproduce, train_encoders, VARIANTS`` keeps working; the recipes
(``REPRODUCE_RECIPES``) and variants are the same objects, so a change to one is seen by both names."""

from .studies.reproduction import *  # noqa: F401,F403
