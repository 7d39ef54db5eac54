"""Evaluation of relation encoders: Table 2 relation selection, Table 3 k-NN probes, identity leakage, t-SNE."""

from ..data.splits import PAPER_CONDITIONS, Condition, SceneSplit, make_split
from ..models.heads import RelationSelectionHead
from .evaluate import EvalConfig, evaluate
from .paper import PAPER_TABLE2, PAPER_TABLE3
from .selection import FitConfig
from .stages import EvalContext, Probe, register_probe, registered_probes, unregister_probe
from .zoo_metrics import measure_zoo_metrics

__all__ = [
    "PAPER_CONDITIONS",
    "PAPER_TABLE2",
    "PAPER_TABLE3",
    "Condition",
    "EvalConfig",
    "EvalContext",
    "FitConfig",
    "Probe",
    "RelationSelectionHead",
    "SceneSplit",
    "evaluate",
    "make_split",
    "measure_zoo_metrics",
    "register_probe",
    "registered_probes",
    "unregister_probe",
]
