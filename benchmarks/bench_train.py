"""Benchmark: our trainer against a straightforward paper-style reference loop, side by side in one run.

The reference is what the paper's PyTorch-VAE based code does: a ``DataLoader`` of single pair items,
batch 4, fp32, eager, contiguous tensors, Adam at 3e-4 with ExponentialLR, and for ADVAE a separate adversary
forward for the generator's adversarial term. Ours is ``advae_hub.train.train`` with the ``quick`` recipe
(batch 16, ``precision="auto"``: bf16 autocast where the CPU computes bf16 natively, channels-last, batched gathers,
lr 2e-3).

Both see the same pairs of the same dataset for the same number of samples. Reported: training samples/s
(loop time only) and the loss each reaches, as L_VAE (reconstruction + KL, posterior means, eval mode) on a
fixed evaluation set of pairs, so the two are compared on one yardstick.

Then two more measurements, side by side in the same run:
- K seeds at once vs one after another: forward + backward of K pair encoders (the paper's, batch 16 each,
  bf16 autocast, channels-last), as K sequential modules, as one ``torch.func.vmap`` over stacked weights
  (``stack_module_state``), as one grouped convolution (groups = K), and, as the upper bound no seed
  batching can pass, one shared encoder on the K x 16 batch.
- Throughput as a share of the machine's peak: the peak is estimated as the best of large bf16 and fp32
  matrix products (4096 x 4096, ``torch.mm``) on this CPU; the trainer's achieved rate is its samples/s times
  the FLOPs of one training sample (``torch.utils.flop_counter`` on a generator + adversary step).

It ends with one ``RATIO <name> <value> target <value>`` line per ratio.

    .venv/bin/python benchmarks/bench_train.py [--model advae] [--samples 3840] [--dataset NAME] [--seeds 5]

``--time-to-quality [--runs 5] [--eval-every 480]`` times both to a fixed validation quality instead, as MLPerf
Training does, and prints ``RATIO train_time_to_quality``.

``--candidates 16:2e-3 16:5e-4 8:1e-3`` trains our trainer at each batch size and learning rate after the one
reference loop and prints a line for each (speed and L_VAE against the same reference); the RATIO lines stay
those of the quick recipe's own settings. ``--speedup-only`` skips the seed and peak parts.
"""

from __future__ import annotations

import argparse
import copy
import json
import tempfile
import time

import torch
import torch.nn.functional as F
from torch.utils.data import DataLoader

from advae_hub.data.loading import load_dataset
from advae_hub.models.configuration_advae import ADVAEConfig
from advae_hub.models.modeling_advae import MODEL_CLASSES
from advae_hub.train.recipes import get_recipe
from advae_hub.train.trainer import TrainConfig, train


def reference_loop(
    model_type: str, pairs, samples: int, seed: int, every: int | None = None, on_eval=None
) -> tuple[torch.nn.Module, float]:
    """The paper-style loop for ``samples`` samples: (model, samples/s). ``on_eval(model, seen)`` runs after every
    ``every`` samples (its time is not part of the samples/s; a time-to-quality clock counts it)."""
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
            if every and seen % every == 0:
                t_eval = time.perf_counter()
                on_eval(model, seen)
                model.train()
                t0 += time.perf_counter() - t_eval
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


def time_to_quality(times: list[float | None]) -> float | None:
    """MLPerf's score of several runs: drop the fastest and the slowest, average the rest (None: a run that never
    reached the target, which makes the whole measurement miss it)."""
    if any(t is None for t in times):
        return None
    kept = sorted(times)[1:-1] if len(times) >= 3 else sorted(times)
    return sum(kept) / len(kept)


def reference_to_quality(
    model_type: str, pairs, val_pairs, samples: int, every: int, seed: int
) -> list[tuple[float, int, float]]:
    """One reference run with a validation L_VAE every ``every`` samples: (seconds since start, samples, loss)
    per evaluation, the clock running through the evaluations as MLPerf's does."""
    curve, t0 = [], time.perf_counter()

    def evaluate(model, seen):
        loss = eval_loss(model, val_pairs)
        curve.append((time.perf_counter() - t0, seen, loss))

    reference_loop(model_type, pairs, samples, seed, every=every, on_eval=evaluate)
    return curve


def ours_to_quality(
    model_type: str, ds, val_pairs, target: float, every: int, max_samples: int, seed: int, batch: int, lr: float
) -> tuple[float | None, list[tuple[float, int, float]]]:
    """Our training step (``advae_hub.train.trainer._gen_step``: the quick recipe's batch, learning rate,
    precision and memory format, the trainer's batched gathers and sample order) with a validation L_VAE every
    ``every`` samples; stops at the first evaluation at or below ``target``. Returns (seconds to the target or
    None, the curve); the clock counts set-up and evaluations, not the checkpoints a ``train`` run would write."""
    from advae_hub.train.trainer import _gen_step, build_model
    from advae_hub.utils.amp import choose_precision

    t0 = time.perf_counter()
    quick = get_recipe("quick")
    cfg = TrainConfig(
        model=model_type, recipe="quick", dataset=ds.name, seed=seed, batch_size=batch, lr=lr, progress=False
    )
    torch.manual_seed(seed)
    model = build_model(cfg, quick, ds)
    pairs = ds.pairs(model.transforms(), progress=False)
    torch.manual_seed(cfg.noise_stream_seed)
    fmt = torch.channels_last if quick.channels_last else torch.contiguous_format
    amp = choose_precision(quick.precision).dtype
    model = model.to(memory_format=fmt).train()
    opts = {"gen": torch.optim.Adam(model.generator_parameters(), lr=lr)}
    if model_type == "advae":
        opts["adv"] = torch.optim.Adam(model.adversary_parameters(), lr=lr)
    scheds = [torch.optim.lr_scheduler.ExponentialLR(o, gamma=quick.gamma) for o in opts.values()]
    steps_per_epoch, steps_per_eval = len(pairs) // batch, max(1, every // batch)
    curve, step = [], 0
    for epoch in range(-(-max_samples // (steps_per_epoch * batch))):
        perm = torch.randperm(len(pairs), generator=torch.Generator().manual_seed(seed * 100003 + epoch))
        for k in range(steps_per_epoch):
            tensors = pairs.batch(perm[k * batch : (k + 1) * batch])
            _gen_step(model, [t.contiguous(memory_format=fmt) for t in tensors], opts, 1, amp, step=step)
            step += 1
            if step % steps_per_eval == 0:
                loss = eval_loss(model, val_pairs)
                model.train()
                curve.append((time.perf_counter() - t0, step * batch, loss))
                if loss <= target:
                    return curve[-1][0], curve
            if step * batch >= max_samples:
                return None, curve
        for sched in scheds:
            sched.step()
    return None, curve


def _timed(fn, repeats: int = 6) -> float:
    fn()  # warm-up (oneDNN primitive creation)
    t = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t) / repeats


def seeds_at_once(k: int, batch: int = 16, architecture: dict | None = None) -> dict[str, float]:
    """Seconds per forward + backward of K pair encoders (the paper's, or ``architecture``'s ADVAEConfig
    fields), four ways (see the module docstring)."""
    from torch.func import functional_call, stack_module_state, vmap

    from advae_hub.models.modeling_advae import Encoder
    from advae_hub.utils.amp import autocast, autocast_dtype

    cfg = ADVAEConfig(**(architecture or {}))
    amp = autocast_dtype("bf16", torch.device("cpu"))
    cl = torch.channels_last
    torch.manual_seed(0)
    encoders = [Encoder(cfg).to(memory_format=cl) for _ in range(k)]
    x = torch.rand(k, batch, 3, cfg.image_size, cfg.image_size)

    def backward(mu, lv):
        (mu.float().sum() + lv.float().sum()).backward()

    def sequential():
        for e, xi in zip(encoders, x):
            with autocast("cpu", amp):
                backward(*e(xi.contiguous(memory_format=cl)))

    shared = Encoder(cfg).to(memory_format=cl)
    xb = x.flatten(0, 1).contiguous(memory_format=cl)

    def one_batch():
        with autocast("cpu", amp):
            backward(*shared(xb))

    params, buffers = stack_module_state(encoders)
    base = copy.deepcopy(encoders[0]).to("meta")

    def vmapped():
        with autocast("cpu", amp):
            backward(*vmap(lambda p, b, xi: functional_call(base, (p, b), (xi,)))(params, buffers, x))

    weights = [
        (torch.randn(k * h, c, 3, 3) * 0.05).requires_grad_()
        for c, h in zip((3, *cfg.hidden_dims[:-1]), cfg.hidden_dims)
    ]
    bns = [torch.nn.BatchNorm2d(k * h) for h in cfg.hidden_dims]

    def grouped():
        h = x.transpose(0, 1).reshape(batch, k * 3, cfg.image_size, cfg.image_size).contiguous(memory_format=cl)
        with autocast("cpu", amp):
            for w, bn in zip(weights, bns):
                h = F.relu(bn(F.conv2d(h, w, stride=2, padding=1, groups=k)))
            h.float().sum().backward()

    return {
        "sequential": _timed(sequential),
        "vmap": _timed(vmapped),
        "grouped_conv": _timed(grouped),
        "shared_weights_bound": _timed(one_batch),
    }


def trainer_seeds_at_once(k: int, dataset, steps: int, architecture: dict | None, model: str) -> dict[str, float]:
    """Training samples/s of K seeds through the trainer: one seed group (``train_group``) vs K runs one after
    another, the same steps each (loop time only, as the trainer measures it)."""
    from advae_hub.train.trainer import train_group

    def cfg(tmp, seed):
        return TrainConfig(
            model=model,
            recipe="quick",
            dataset=dataset.name,
            output_dir=f"{tmp}/seed{seed}",
            seed=seed,
            max_steps=steps,
            checkpoint_every=10**9,
            checkpoint_every_s=None,
            progress=False,
            model_overrides=dict(architecture or {}),
        )

    with tempfile.TemporaryDirectory() as tmp:
        alone = 0.0
        for s in range(k):
            m = MODEL_CLASSES[model].from_pretrained(train(cfg(tmp + "/alone", s), dataset=dataset))
            alone += steps * get_recipe("quick").batch_size / m.config.metrics["train_samples_per_s"]
        finals = train_group([cfg(tmp + "/group", s) for s in range(k)], dataset=dataset, group_dir=f"{tmp}/group")
        group = (
            steps
            * get_recipe("quick").batch_size
            / MODEL_CLASSES[model].from_pretrained(finals[0]).config.metrics["train_samples_per_s"]
        )
    return {"one_after_another_s": alone, "group_s": group}


def machine_peak_flops() -> tuple[float, str]:
    best, which = 0.0, ""
    for dtype in (torch.bfloat16, torch.float32):
        a, b = torch.randn(4096, 4096, dtype=dtype), torch.randn(4096, 4096, dtype=dtype)
        s = _timed(lambda a=a, b=b: torch.mm(a, b), repeats=3)
        rate = 2 * 4096**3 / s
        if rate > best:
            best, which = rate, str(dtype).removeprefix("torch.")
    return best, which


def flops_per_sample(model_type: str, batch: int = 16) -> float:
    from torch.utils.flop_counter import FlopCounterMode

    from advae_hub.train.trainer import _gen_step

    model = MODEL_CLASSES[model_type](ADVAEConfig(model_type=model_type)).train()
    opts = {"gen": torch.optim.Adam(model.generator_parameters(), lr=1e-4)}
    if model_type == "advae":
        opts["adv"] = torch.optim.Adam(model.adversary_parameters(), lr=1e-4)
    batch_t = list(torch.rand(3, batch, 3, 64, 64))
    with FlopCounterMode(display=False) as counter:
        _gen_step(model, batch_t, opts, world=1)
    return counter.get_total_flops() / batch


def parse_candidate(text: str) -> tuple[int, float]:
    try:
        batch, lr = text.split(":")
        return int(batch), float(lr)
    except ValueError:
        raise argparse.ArgumentTypeError(f"takes BATCH:LR pairs such as 16:5e-4, got {text!r}") from None


def print_ratios(ratios: list[tuple[str, float, float]]) -> None:
    for name, value, target in ratios:
        digits = 4 if name == "share_of_peak" else 3  # a share of peak is small: one digit more
        print(f"RATIO {name} {value:.{digits}f} target {target:g}")


def train_ours(model_type: str, ds, pairs, samples: int, seed: int, batch: int, lr: float) -> tuple[float, float]:
    """Our trainer (quick recipe, ``batch`` and ``lr``) for ``samples`` training samples: (samples/s, eval L_VAE)."""
    with tempfile.TemporaryDirectory() as tmp:
        steps = samples // batch
        epochs = -(-samples // (len(pairs) // batch * batch))
        cfg = TrainConfig(
            model=model_type,
            recipe="quick",
            dataset=ds.name,
            output_dir=tmp,
            seed=seed,
            epochs=epochs,
            max_steps=steps,
            batch_size=batch,
            lr=lr,
            checkpoint_every=10**9,
            checkpoint_every_s=None,
            progress=False,
        )
        ours = MODEL_CLASSES[model_type].from_pretrained(train(cfg, dataset=ds))
    return ours.config.metrics["train_samples_per_s"], eval_loss(ours, pairs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default="advae", choices=sorted(MODEL_CLASSES))
    ap.add_argument("--samples", type=int, default=3840, help="training samples for each side (4 epochs of mini)")
    ap.add_argument("--dataset", default="advae-hub/tabletop-relations-mini")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--seeds", type=int, default=5, help="K of the seeds-at-once measurement")
    ap.add_argument(
        "--seeds-architecture",
        choices=("paper", "quick"),
        default="paper",
        help="encoder of the seeds-at-once measurement: the paper's, or the quick reproduction's (32 px, half width)",
    )
    ap.add_argument("--group-steps", type=int, default=60, help="training steps per seed of the seed-group measurement")
    ap.add_argument(
        "--candidates",
        nargs="+",
        default=[],
        metavar="BATCH:LR",
        type=parse_candidate,
        help="other batch sizes and learning rates of our trainer to compare with the same reference",
    )
    ap.add_argument(
        "--speedup-only", action="store_true", help="only the reference loop and our trainer (no seeds, no peak)"
    )
    ap.add_argument(
        "--time-to-quality",
        action="store_true",
        help="time to a fixed validation L_VAE instead (MLPerf's rule; see main_time_to_quality)",
    )
    ap.add_argument(
        "--runs", type=int, default=5, help="runs per side of --time-to-quality (fastest and slowest dropped)"
    )
    ap.add_argument(
        "--eval-every", type=int, default=480, help="samples between the validation evaluations of --time-to-quality"
    )
    ap.add_argument(
        "--val-dataset", default="advae-hub/tabletop-relations-val", help="validation scenes of --time-to-quality"
    )
    args = ap.parse_args()
    if args.time_to_quality:
        main_time_to_quality(args)
        return

    from advae_hub.utils.amp import choose_precision
    from advae_hub.utils.hardware import cpu_kind

    ds = load_dataset(args.dataset)
    pairs = ds.pairs(progress=False)
    quick = get_recipe("quick")
    print(
        f"dataset {ds.name}@{ds.version}: {len(pairs)} pairs; {args.samples} training samples each; "
        f"torch threads {torch.get_num_threads()}; CPU {cpu_kind().label}, precision auto -> {choose_precision('auto').used}"
    )

    ref_model, ref_sps = reference_loop(args.model, pairs, args.samples, args.seed)
    ref_loss = eval_loss(ref_model, pairs)
    print(f"reference (batch 4, fp32, eager): {ref_sps:7.1f} samples/s   eval L_VAE {ref_loss:.5f}")

    ours_sps, ours_loss = train_ours(args.model, ds, pairs, args.samples, args.seed, quick.batch_size, quick.lr)
    print(
        f"ours (quick recipe, batch {quick.batch_size}, lr {quick.lr:g}, {quick.precision}): {ours_sps:7.1f} samples/s   "
        f"eval L_VAE {ours_loss:.5f}"
    )
    ratio = ours_sps / ref_sps
    verdict = "met" if ratio >= 3 and ours_loss <= ref_loss else "NOT met"
    print(f"speed-up {ratio:.2f}x; loss ours/reference {ours_loss / ref_loss:.3f} (target >= 3x at <= loss: {verdict})")
    for batch, lr in args.candidates:
        sps, loss = train_ours(args.model, ds, pairs, args.samples, args.seed, batch, lr)
        print(
            f"candidate batch {batch}, lr {lr:g}: {sps:7.1f} samples/s ({sps / ref_sps:.2f}x)   eval L_VAE {loss:.5f} "
            f"({loss / ref_loss:.3f} of the reference)"
        )
    ratios = [("train_speedup", ratio, 3), ("train_loss_vs_reference", ours_loss / ref_loss, 1)]
    if args.speedup_only:
        print_ratios(ratios)
        return
    from advae_hub.studies.reproduction import QUICK_ARCHITECTURE

    seeds = seeds_at_once(args.seeds, architecture=QUICK_ARCHITECTURE if args.seeds_architecture == "quick" else None)
    print(f"{args.seeds} seeds, forward + backward of the {args.seeds_architecture} pair encoder (batch 16 each):")
    for k, v in seeds.items():
        print(f"  {k:>22}: {1000 * v:7.1f} ms   ({seeds['sequential'] / v:.2f}x sequential)")
    best = max((k for k in seeds if k not in ("sequential", "shared_weights_bound")), key=lambda k: -seeds[k])
    arch = QUICK_ARCHITECTURE if args.seeds_architecture == "quick" else None
    group = trainer_seeds_at_once(args.seeds, ds, args.group_steps, arch, args.model)
    print(
        f"{args.seeds} {args.model} seeds through the trainer ({args.seeds_architecture} architecture, {args.group_steps} steps "
        f"each): one after another {group['one_after_another_s']:.1f} s, as one seed group {group['group_s']:.1f} s "
        f"({group['one_after_another_s'] / group['group_s']:.2f}x)"
    )
    peak, peak_dtype = machine_peak_flops()
    fps = flops_per_sample(args.model)
    achieved = fps * ours_sps
    print(
        f"peak estimate {peak / 1e9:.1f} GFLOP/s ({peak_dtype} 4096^2 matmul); one {args.model} training sample "
        f"{fps / 1e9:.2f} GFLOP; ours {achieved / 1e9:.1f} GFLOP/s = {100 * achieved / peak:.1f} % of peak"
    )
    print(
        json.dumps(
            {
                "model": args.model,
                "samples": args.samples,
                "reference_samples_per_s": ref_sps,
                "ours_samples_per_s": ours_sps,
                "speedup": ratio,
                "reference_eval_loss": ref_loss,
                "ours_eval_loss": ours_loss,
                "seeds_seconds": seeds,
                "peak_flops": peak,
                "flops_per_sample": fps,
                "seed_group_seconds": group,
            }
        )
    )
    print_ratios(
        ratios
        + [
            ("seeds_at_once_trainer", group["one_after_another_s"] / group["group_s"], 2),
            (f"seeds_at_once_{best}", seeds["sequential"] / seeds[best], 2),
            ("seeds_shared_weights_bound", seeds["sequential"] / seeds["shared_weights_bound"], 2),
            ("share_of_peak", achieved / peak, 1),
        ]
    )


def main_time_to_quality(args) -> None:
    """Time to quality, as MLPerf Training scores it: the target is the reference loop's validation L_VAE at the end
    of its budget (``--samples``; the worst of its ``--runs`` runs, so that every reference run reaches it), checked
    every ``--eval-every`` samples with the clock running through evaluations; each side's time is the mean of its
    runs without the fastest and the slowest; the score is reference time / ours. Our trainer gets up to 4x the
    reference's samples to reach the target."""
    from advae_hub.utils.amp import choose_precision
    from advae_hub.utils.hardware import cpu_kind

    ds = load_dataset(args.dataset)
    pairs = ds.pairs(progress=False)
    val_pairs = load_dataset(args.val_dataset).pairs(progress=False)
    quick = get_recipe("quick")
    choice = choose_precision(quick.precision)
    print(
        f"time to quality: {args.model} on {ds.name}@{ds.version}, validation L_VAE on {args.val_dataset} "
        f"(256 pairs) every {args.eval_every} samples; {args.runs} runs per side (seeds {args.seed}..); "
        f"CPU {cpu_kind().label}, {torch.get_num_threads()} torch threads; ours in {choice.used} ({choice.reason})"
    )
    ref_curves = [
        reference_to_quality(args.model, pairs, val_pairs, args.samples, args.eval_every, args.seed + r)
        for r in range(args.runs)
    ]
    target = max(c[-1][2] for c in ref_curves)
    ref_times = [next(t for t, _, loss in c if loss <= target) for c in ref_curves]
    for r, (c, t) in enumerate(zip(ref_curves, ref_times)):
        print(f"reference run {r}: final L_VAE {c[-1][2]:.5f}, target reached at {t:.1f} s")
    ours = [
        ours_to_quality(
            args.model,
            ds,
            val_pairs,
            target,
            args.eval_every,
            4 * args.samples,
            args.seed + r,
            quick.batch_size,
            quick.lr,
        )
        for r in range(args.runs)
    ]
    for r, (t, c) in enumerate(ours):
        reached = f"target reached at {t:.1f} s after {c[-1][1]} samples" if t is not None else "target NOT reached"
        print(f"ours run {r}: {reached} (last L_VAE {c[-1][2]:.5f})")
    ref_t, ours_t = time_to_quality(ref_times), time_to_quality([t for t, _ in ours])
    print(
        f"target validation L_VAE {target:.5f}; reference {ref_t:.1f} s"
        + (f", ours {ours_t:.1f} s" if ours_t is not None else ", ours did not reach it")
    )
    print(
        json.dumps(
            {
                "model": args.model,
                "target": target,
                "reference_seconds": ref_times,
                "ours_seconds": [t for t, _ in ours],
                "reference_curves": ref_curves,
                "ours_curves": [c for _, c in ours],
                "cpu_kind": cpu_kind().label,
                "precision": choice.to_dict(),
            }
        )
    )
    print_ratios([("train_time_to_quality", ref_t / ours_t if ours_t else 0.0, 3)])


if __name__ == "__main__":
    main()
