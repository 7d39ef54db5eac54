"""The probe registry of ``evaluate``: what a probe is, the context every probe reads, and the encoder runs and
batches its hooks fill.

``evaluate`` runs in stages and calls every registered probe at each stage, in registration order:

1. ``section(ctx)``: the probe's initial entry ``results[probe.key]`` (setup; ``None``: no entry this run).
2. ``baseline(ctx)``: its rows for the encoder-free baselines (Displacement, raw pixels).
3. ``encoder(ctx, run, model, pairs)``: what needs the encoder itself, one encoder at a time (pass 1).
4. ``batched(ctx, batch)``: every encoder of one feature size at once (pass 2), timed into
   ``meta.probe_seconds[probe.timing]`` when ``timing`` is set.
5. ``collect(ctx, label, runs)``: its entries in ``results`` for one group of encoders (the seeds of a label).
6. ``plot(ctx, out)``: its figures.

Every hook is optional. A probe keeps what it computed for an encoder in ``run.probes[probe.name]``
(``probe.state(run)``). See docs/evaluation.md ("Adding a probe").
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from . import features as F
from .selection import fit_frozen_heads


@dataclass
class EncoderRun:
    """One encoder's pair embeddings of the evaluation set (pass 1) and what each probe kept for it."""

    label: str
    seed: int
    embeddings: np.ndarray  # one row per pair of the evaluation set
    probes: dict = field(default_factory=dict)  # probe name -> that probe's state for this encoder


@dataclass
class EvalContext:
    """What ``evaluate`` computes once and every probe reads.

    Attributes:
        cfg: the EvalConfig.
        dataset / pairs: the evaluation dataset and its pairs (default crop).
        groups: label -> encoders (the Pixels baseline included when it is evaluated).
        n_seeds: encoders of the largest group (the raw-pixel baseline is repeated this often).
        targets / target_ids: per scene, the index of the object in ``cfg.relation`` and its catalog id.
        available / conds / splits: the dataset's conditions, those evaluated, and condition -> SceneSplit.
        head_jobs: (condition, head seed) of every frozen selection head of one encoder.
        labels: the pairs' labels as arrays (``relation``, ``axis``, ``catalog_id``, ...); ``ids`` their catalog ids.
        probe_fit / probe_test: pair rows that fit and score the leakage and relation probes (other scenes).
        probe_rows / probe_objects / probe_tr / probe_te: the two concatenated, the object crops of those rows,
            and the fitting / scoring positions in them.
        transfers / source_split: the TransferSets of unseen shapes (one per ``cfg.transfer_datasets``) and the
            condition-0 split their heads train on (None without transfer sets).
        results: the results dict being built (``results[probe.key]`` is the probe's section).
        artifacts: what probes hand to later stages that is not a result (e.g. t-SNE panels).
    """

    cfg: object
    dataset: object
    pairs: object
    groups: dict
    n_seeds: int
    targets: np.ndarray
    target_ids: np.ndarray
    available: dict
    conds: tuple
    splits: dict
    head_jobs: list
    labels: dict
    ids: np.ndarray
    probe_fit: np.ndarray
    probe_test: np.ndarray
    probe_rows: np.ndarray
    probe_objects: object
    probe_tr: np.ndarray
    probe_te: np.ndarray
    transfers: list = field(default_factory=list)
    source_split: object | None = None
    results: dict = field(default_factory=dict)
    artifacts: dict = field(default_factory=dict)

    @property
    def pairs_per_scene(self) -> int:
        return self.pairs.n_pairs_per_scene

    def pairs_for(self, model):
        """The evaluation pairs cut as ``model``'s weights expect (``transforms()``); same rows as ``pairs``."""
        return pairs_for(self.dataset, self.pairs, model, self.cfg.progress)

    @cached_property
    def displacement(self) -> np.ndarray:
        """The Displacement baseline's pair features (box geometry: no encoder, no identity)."""
        return F.displacement_features(self.pairs)

    @cached_property
    def raw_pixels(self) -> np.ndarray:
        """The raw-pixel baseline's pair features (all of the identity)."""
        return F.pixel_features(self.pairs)

    def baseline_features(self) -> dict[str, np.ndarray]:
        """Baseline name -> pair features, in the order of the results."""
        return {"displacement": self.displacement, "raw_pixels": self.raw_pixels}

    def frozen_heads(self, per_scene_feats: np.ndarray) -> dict[int, list[float]]:
        """Test accuracy of every (condition, head seed) head on one set of per-scene features, as one batch."""
        r = fit_frozen_heads(
            per_scene_feats,
            self.targets,
            [self.splits[c] for c, _ in self.head_jobs],
            [h for _, h in self.head_jobs],
            self.cfg.head,
        )
        return {c: [float(a) for (cc, _), a in zip(self.head_jobs, r["test"]) if cc == c] for c in self.conds}


def pairs_for(dataset, pairs, model, progress: bool = False):
    """``pairs`` cut as ``model.transforms()`` says. Cheap after the first call per crop setting: the dataset
    keeps its decoded crops (data.crop_cache)."""
    crop = model.transforms()
    return pairs if crop == pairs.crop else dataset.pairs(crop, progress=progress)


class ProbeBatch:
    """The encoder runs of one feature size (pass 2), with their per-scene features computed once for all probes."""

    def __init__(self, ctx: EvalContext, dim: int, runs: list[EncoderRun]):
        self.ctx, self.dim, self.runs = ctx, dim, runs

    def __iter__(self):
        return iter(self.runs)

    def __len__(self) -> int:
        return len(self.runs)

    @property
    def seeds(self) -> list[int]:
        return [r.seed for r in self.runs]

    @cached_property
    def per_scene(self) -> np.ndarray:
        """(encoders, scenes, N - 1, dim): each run's embeddings per scene."""
        return np.stack([F.per_scene(r.embeddings, self.ctx.pairs) for r in self.runs])


class Probe:
    """A named probe of ``evaluate``; override the hooks it needs (all optional).

    name: unique registry name (also the key of ``run.probes``).
    key: its section of results.json (None: it writes no section, e.g. a figure only).
    timing: its key in ``meta.probe_seconds`` (the seconds of its ``batched`` hook, summed over feature sizes;
        None: not timed there).
    required: the report reads its section, so ``evaluate(probes=...)`` refuses a selection without it.
    """

    name: str = ""
    key: str | None = None
    timing: str | None = None
    required: bool = False

    def state(self, run: EncoderRun) -> dict:
        """This probe's state of one encoder run."""
        return run.probes.setdefault(self.name, {})

    def section(self, ctx: EvalContext) -> dict | None:
        """The initial ``results[self.key]`` (None: no section this run)."""
        return {}

    def baseline(self, ctx: EvalContext) -> None:
        """Rows of the encoder-free baselines (``ctx.displacement``, ``ctx.raw_pixels``)."""

    def encoder(self, ctx: EvalContext, run: EncoderRun, model, pairs) -> None:
        """Pass 1, one encoder: ``model`` and the evaluation ``pairs`` cut as it expects."""

    def batched(self, ctx: EvalContext, batch: ProbeBatch) -> None:
        """Pass 2: every encoder of one feature size at once."""

    def collect(self, ctx: EvalContext, label: str, runs: list[EncoderRun]) -> None:
        """Write this probe's entries of one group (the seeds of ``label``) into ``ctx.results``."""

    def plot(self, ctx: EvalContext, out: Path) -> None:
        """Draw this probe's figures into ``out``."""

    def __repr__(self) -> str:
        return f"<probe {self.name!r}>"


_PROBES: dict[str, Probe] = {}


def register_probe(probe=None, *, overwrite: bool = False):
    """Register a probe: a Probe instance, or a Probe subclass (instantiated without arguments). Usable as a
    class decorator (``@register_probe`` or ``@register_probe(overwrite=True)``); returns what it was given.
    Probes run in registration order, after the built-in ones."""

    def add(p):
        obj = p() if isinstance(p, type) else p
        if not isinstance(obj, Probe) or not obj.name:
            raise ConfigError(f"a probe is a Probe with a name, got {p!r}")
        if obj.name in _PROBES and not overwrite:
            raise ConfigError(f"a probe named {obj.name!r} is already registered (pass overwrite=True to replace it)")
        _PROBES[obj.name] = obj
        return p

    return add if probe is None else add(probe)


def unregister_probe(name: str) -> Probe:
    """Remove a registered probe; returns it."""
    try:
        return _PROBES.pop(name)
    except KeyError:
        raise ConfigError(f"no probe named {name!r}; registered: {list(_PROBES)}") from None


def registered_probes() -> tuple[Probe, ...]:
    """The registered probes, in the order ``evaluate`` runs them."""
    from . import probe_kinds  # noqa: F401  (registers the built-in probes)

    return tuple(_PROBES.values())


def get_probe(name: str) -> Probe:
    registered_probes()
    if name not in _PROBES:
        raise ConfigError(f"no probe named {name!r}; registered: {list(_PROBES)}")
    return _PROBES[name]


def resolve_probes(probes=None) -> tuple[Probe, ...]:
    """``evaluate``'s probes: None for every registered probe, else names or Probe objects (in that order)."""
    if probes is None:
        chosen = registered_probes()
    else:
        chosen = tuple(get_probe(p) if isinstance(p, str) else p for p in probes)
        bad = [p for p in chosen if not isinstance(p, Probe)]
        if bad:
            raise ConfigError(f"probes are registered names or Probe objects, got {bad}")
        missing = [p.name for p in registered_probes() if p.required and p.name not in {q.name for q in chosen}]
        if missing:
            raise ConfigError(f"the report reads the sections of probes {missing}: keep them in probes=")
    names = [p.name for p in chosen]
    if len(set(names)) != len(names):
        raise ConfigError(f"probe names must be unique, got {names}")
    return chosen
