"""Transfer to unseen shapes: relation-selection heads trained on scenes of the evaluation set's catalog are
tested on scenes of another catalog (``advae-hub/tabletop-relations-novel`` and ``-meshes``: shapes and colours no
encoder or head has seen), with the encoder frozen as trained, and after unsupervised fine-tuning (the VAE objective, no
labels) on the novel set's *other* scenes. Displacement (box geometry, no pixels) is the geometric reference."""

from __future__ import annotations

import copy
import tempfile
from dataclasses import dataclass

import numpy as np

from ..data.splits import SceneSplit
from . import features as F
from .selection import FitConfig, fit_frozen_heads


@dataclass
class TransferSet:
    """The novel dataset's pairs, its test scenes (a seeded half) and its adaptation scenes (the other half)."""

    dataset: object
    pairs: object
    targets: np.ndarray
    test: np.ndarray
    adapt: np.ndarray

    @classmethod
    def build(cls, dataset, relation: str, seed: int, progress: bool = False) -> "TransferSet":
        pairs = dataset.pairs(progress=progress)
        targets, _ = F.scene_targets(pairs, relation)
        perm = np.random.default_rng(seed).permutation(len(targets))
        half = len(perm) // 2
        return cls(dataset, pairs, targets, np.sort(perm[half:]), np.sort(perm[:half]))

    @property
    def key(self) -> str:
        """``name@version`` of the held-out set: its key in ``results["transfer"]``."""
        return f"{self.dataset.name}@{self.dataset.version}"

    def pairs_for(self, crop) -> object:
        """The novel set's pairs cut as ``crop`` says (an encoder's ``transforms()``); the default crop's are ``pairs``."""
        # cheap after the first call: the dataset keeps decoded crops per crop setting (data.crop_cache)
        return self.pairs if crop == self.pairs.crop else self.dataset.pairs(crop, progress=False)

    def accuracy(
        self,
        source_feats: np.ndarray,
        source_targets: np.ndarray,
        source_split: SceneSplit,
        novel_feats: np.ndarray,
        head_seeds,
        fit: FitConfig,
    ) -> list[float]:
        """Test accuracy on the novel test scenes of heads trained on the source split (one per head seed).

        ``source_feats`` (S, N - 1, d) and ``novel_feats`` (S', N - 1, d) are per-scene features."""
        return self.accuracies([source_feats], source_targets, source_split, [novel_feats], head_seeds, fit)[0]

    def accuracies(
        self,
        source_feats: list[np.ndarray],
        source_targets: np.ndarray,
        source_split: SceneSplit,
        novel_feats: list[np.ndarray],
        head_seeds,
        fit: FitConfig,
    ) -> list[list[float]]:
        """``accuracy`` for several feature sets (one per encoder) at once: all their heads train as one
        batched computation (``fit_frozen_heads`` with a feature index)."""
        stacked = []
        for src, nov in zip(source_feats, novel_feats):
            if src.shape[1:] != nov.shape[1:]:
                raise ValueError(
                    f"transfer needs scenes with the same number of objects and feature size: source "
                    f"{src.shape[1:]}, novel {nov.shape[1:]}"
                )
            stacked.append(np.concatenate([src, nov[self.test]]))
        if len({f.shape for f in stacked}) > 1:
            raise ValueError("transfer.accuracies needs feature sets of one shape; call it per feature size")
        n = len(source_feats[0])
        targets = np.concatenate([source_targets, self.targets[self.test]])
        split = SceneSplit(source_split.train, source_split.val, np.arange(n, n + len(self.test)))
        seeds = list(head_seeds)
        acc = fit_frozen_heads(
            np.stack(stacked),
            targets,
            [split] * (len(seeds) * len(stacked)),
            seeds * len(stacked),
            fit,
            feature_index=[f for f in range(len(stacked)) for _ in seeds],
        )["test"]
        return [[float(a) for a in acc[f * len(seeds) : (f + 1) * len(seeds)]] for f in range(len(stacked))]

    def adapted(self, model, seed: int, epochs: int):
        """``model`` fine-tuned without labels on the adaptation scenes (its own recipe's objective)."""
        from ..train.trainer import TrainConfig, train

        with tempfile.TemporaryDirectory() as tmp:
            src = copy.deepcopy(model).save_pretrained(f"{tmp}/init")
            cfg = TrainConfig(
                model=model.config.model_type,
                recipe="quick",
                dataset=self.dataset.name,
                dataset_version=self.dataset.version,
                init_from=str(src),
                output_dir=f"{tmp}/run",
                seed=seed,
                epochs=epochs,
                progress=False,
                checkpoint_every=10**9,
            )
            out = train(cfg, dataset=self.dataset, scenes=self.adapt)
            return type(model).from_pretrained(out)
