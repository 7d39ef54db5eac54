"""Evaluation of relation encoders: Table 2 relation selection, Table 3 k-NN probes, identity leakage, t-SNE."""

from .evaluate import PAPER_TABLE2, PAPER_TABLE3, EvalConfig, evaluate
from .selection import FitConfig, RelationSelectionHead
from .splits import PAPER_CONDITIONS, Condition, SceneSplit, make_split

__all__ = ["PAPER_CONDITIONS", "PAPER_TABLE2", "PAPER_TABLE3", "Condition", "EvalConfig", "FitConfig",
           "RelationSelectionHead", "SceneSplit", "evaluate", "make_split"]
