"""Benchmark: our trainer against a straightforward paper-style reference loop, side by side in one run.

The reference is what the paper's PyTorch-VAE based code does: a ``DataLoader`` of single pair items,
batch 4, fp32, eager, contiguous tensors, Adam at 3e-4 with ExponentialLR, and for ADVAE a separate adversary
forward for the generator's adversarial term. Ours is ``advae_hub.train.train`` with the ``quick`` recipe
(batch 32, bf16 autocast where the CPU has bf16 kernels, channels-last, batched gathers, lr 1e-3).

Both see the same pairs of the same dataset for the same number of samples. Reported: training samples/s
(loop time only) and the loss each reaches, as L_VAE (reconstruction + KL, posterior means, eval mode) on a
fixed evaluation set of pairs, so the two are compared on one yardstick.

    .venv/bin/python scripts/bench_train.py [--model advae] [--samples 3840] [--dataset NAME]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time

import torch
from torch.utils.data import DataLoader

from advae_hub.data.loading import load_dataset
from advae_hub.models.configuration_advae import ADVAEConfig
from advae_hub.models.modeling_advae import MODEL_CLASSES
from advae_hub.train.recipes import get_recipe
from advae_hub.train.trainer import TrainConfig, train


def reference_loop(model_type: str, pairs, samples: int, seed: int) -> tuple[torch.nn.Module, float]:
    paper = get_recipe("paper")
    torch.manual_seed(seed)
    model = MODEL_CLASSES[model_type](ADVAEConfig(model_type=model_type, kld_weight=paper.kld_weight)).train()
    gen = torch.optim.Adam(model.generator_parameters(), lr=paper.lr)
    sched = torch.optim.lr_scheduler.ExponentialLR(gen, gamma=paper.gamma)
    adv_opt = torch.optim.Adam(model.adversary_parameters(), lr=paper.lr) if model_type == "advae" else None
    loader = DataLoader(pairs, batch_size=paper.batch_size, shuffle=True, drop_last=True)
    seen, t0 = 0, time.perf_counter()
    while seen < samples:
        for o_i, o_j, p_ij, _ in loader:
            out = model(o_i, o_j, p_ij)
            loss = model.vae_loss(out, o_i, o_j, p_ij)["vae"]
            if adv_opt is not None:
                loss = loss - model.config.adv_weight * model.adversary_loss(out["z_p"], o_i, o_j)
            gen.zero_grad()
            loss.backward()
            gen.step()
            if adv_opt is not None:
                adv_loss = model.adversary_loss(out["z_p"].detach(), o_i, o_j)
                adv_opt.zero_grad()
                adv_loss.backward()
                adv_opt.step()
            seen += o_i.shape[0]
            if seen >= samples:
                break
        sched.step()
    return model.eval(), seen / (time.perf_counter() - t0)


@torch.no_grad()
def eval_loss(model, pairs, n: int = 256) -> float:
    idx = torch.arange(min(n, len(pairs)))
    o_i, o_j, p_ij = pairs.batch(idx)
    model = model.eval().float()
    out = model(o_i, o_j, p_ij, sample=False)
    return float(model.vae_loss(out, o_i, o_j, p_ij)["vae"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default="advae", choices=sorted(MODEL_CLASSES))
    ap.add_argument("--samples", type=int, default=3840, help="training samples for each side (4 epochs of mini)")
    ap.add_argument("--dataset", default="advae-hub/tabletop-relations-mini")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    ds = load_dataset(args.dataset)
    pairs = ds.pairs(progress=False)
    quick = get_recipe("quick")
    print(f"dataset {ds.name}@{ds.version}: {len(pairs)} pairs; {args.samples} training samples each; "
          f"torch threads {torch.get_num_threads()}; bf16 kernels {torch.ops.mkldnn._is_mkldnn_bf16_supported()}")

    ref_model, ref_sps = reference_loop(args.model, pairs, args.samples, args.seed)
    ref_loss = eval_loss(ref_model, pairs)
    print(f"reference (batch 4, fp32, eager): {ref_sps:7.1f} samples/s   eval L_VAE {ref_loss:.5f}")

    with tempfile.TemporaryDirectory() as tmp:
        steps = args.samples // quick.batch_size
        epochs = -(-args.samples // (len(pairs) // quick.batch_size * quick.batch_size))
        cfg = TrainConfig(model=args.model, recipe="quick", dataset=ds.name, output_dir=tmp, seed=args.seed,
                          epochs=epochs, max_steps=steps, checkpoint_every=10**9, progress=False)
        final = train(cfg, dataset=ds)
        ours = MODEL_CLASSES[args.model].from_pretrained(final)
        ours_sps = ours.config.metrics["train_samples_per_s"]
    ours_loss = eval_loss(ours, pairs)
    print(f"ours (quick recipe, batch {quick.batch_size}, {quick.precision}): {ours_sps:7.1f} samples/s   eval L_VAE {ours_loss:.5f}")
    ratio = ours_sps / ref_sps
    verdict = "met" if ratio >= 3 and ours_loss <= ref_loss else "NOT met"
    print(f"speed-up {ratio:.2f}x; loss ours/reference {ours_loss / ref_loss:.3f} (target >= 3x at <= loss: {verdict})")
    print(json.dumps({"model": args.model, "samples": args.samples, "reference_samples_per_s": ref_sps,
                      "ours_samples_per_s": ours_sps, "speedup": ratio, "reference_eval_loss": ref_loss,
                      "ours_eval_loss": ours_loss}))


if __name__ == "__main__":
    main()
