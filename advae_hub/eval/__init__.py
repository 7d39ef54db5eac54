"""Evaluation of relation encoders: Table 2 relation selection, Table 3 k-NN probes, identity leakage, t-SNE."""

from ..data.splits import PAPER_CONDITIONS, Condition, SceneSplit, make_split
from ..models.heads import RelationSelectionHead
from .evaluate import EvalConfig, evaluate
from .paper import PAPER_TABLE2, PAPER_TABLE3
from .selection import FitConfig
from .zoo_metrics import measure_zoo_metrics

__all__ = [
    "PAPER_CONDITIONS",
    "PAPER_TABLE2",
    "PAPER_TABLE3",
    "Condition",
    "EvalConfig",
    "FitConfig",
    "RelationSelectionHead",
    "SceneSplit",
    "evaluate",
    "make_split",
    "measure_zoo_metrics",
]
