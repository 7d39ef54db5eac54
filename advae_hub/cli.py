"""`advae-hub` command line: thin wrappers that parse arguments and call the Python API."""

from __future__ import annotations

import argparse
from pathlib import Path
import logging
import sys


def _shard(text: str) -> tuple[int, int]:
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--shard takes I/N such as 0/4, got {text!r}") from None
    if not (n >= 1 and 0 <= i < n):
        raise argparse.ArgumentTypeError(f"--shard I/N needs 0 <= I < N, got {text!r}")
    return i, n


def cmd_doctor(args) -> int:
    from .doctor import report

    text, ok = report()
    print(text)
    return 0 if ok else 1


def cmd_datasets(args) -> int:
    from .data.registry import get_dataset_entry, list_datasets

    for key in list_datasets():
        e = get_dataset_entry(key)
        r = e.recipe
        print(f"{key:45s} {r.n_scenes:5d} scenes  {r.scene.image_size}px  {r.description}")
    return 0


def cmd_render(args) -> int:
    from .data.writer import render_dataset

    path = render_dataset(args.name, args.version, root=args.root, shard=args.shard)
    if path is None:
        print(f"shard {args.shard[0]}/{args.shard[1]} finished; when every shard has, run: advae-hub merge {args.name}"
              + (f" --root {args.root}" if args.root else ""))
    else:
        print(f"dataset ready at {path}")
    return 0


def cmd_merge(args) -> int:
    from .data.writer import merge_dataset

    print(f"dataset ready at {merge_dataset(args.name, args.version, root=args.root)}")
    return 0


def cmd_summary(args) -> int:
    from .data.loading import load_dataset
    from .data.summary import summarize

    ds = load_dataset(args.name, args.version, root=args.root)
    text = summarize(ds, args.out)
    print(text)
    return 0


def cmd_cards(args) -> int:
    from .data.card import dataset_card
    from .data.registry import get_dataset_entry, list_datasets

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for key in list_datasets():
        e = get_dataset_entry(key)
        if e.card:
            (out / e.card).write_text(dataset_card(e))
            print(f"wrote {out / e.card}")
    return 0


def _train_config(args, **extra):
    from .train.trainer import TrainConfig

    return TrainConfig(
        model=args.model, recipe=args.recipe, dataset=args.dataset, dataset_version=args.version,
        output_dir=args.output_dir, seed=args.seed, epochs=args.epochs, batch_size=args.batch_size,
        max_steps=args.max_steps, **extra,
    )


def cmd_train(args) -> int:
    from .train.trainer import train

    print(f"model saved to {train(_train_config(args))}")
    return 0


def cmd_finetune(args) -> int:
    from .models.modeling_advae import RelationAutoencoder
    from .train.trainer import train

    args.model = RelationAutoencoder.from_pretrained(args.init_from).config.model_type
    print(f"fine-tuned model saved to {train(_train_config(args, init_from=args.init_from))}")
    return 0


def cmd_zoo(args) -> int:
    from .models.zoo import build_zoo_model, get_zoo_entry, list_models

    if args.action == "list":
        for name in list_models():
            e = get_zoo_entry(name)
            print(f"{name:16s} {e.config.model_type:6s} recipe={e.recipe or '-':6s} {e.dataset}@{e.dataset_version}  {e.description}")
            if e.metrics:
                print(" " * 17 + "measured: " + ", ".join(f"{k}={v:g}" for k, v in e.metrics.items()))
        return 0
    if not args.name:
        raise ValueError(f"zoo {args.action} needs a NAME; one of {list_models()}")
    if args.action == "build":
        print(f"installed {args.name} at {build_zoo_model(args.name, seed=args.seed)}")
        return 0
    from .models.modeling_advae import RelationAutoencoder

    entry = get_zoo_entry(args.name)
    model = RelationAutoencoder.from_pretrained(args.name)
    print(model.push_to_hub(args.repo_id or entry.hub_repo_id))
    return 0


def _model_groups(specs: list[str]) -> dict[str, list]:
    """``LABEL=SPEC[,SPEC...]`` or ``SPEC`` (a zoo name, directory or Hub id; label = the spec) -> loaded groups."""
    from . import load_model

    groups: dict[str, list] = {}
    for spec in specs:
        label, _, paths = spec.rpartition("=") if "=" in spec else (spec, "", spec)
        groups.setdefault(label, []).extend(load_model(p) for p in paths.split(",") if p)
    return groups


def cmd_eval(args) -> int:
    from .eval.evaluate import EvalConfig, evaluate

    cfg = EvalConfig(dataset=args.dataset, dataset_version=args.version, output_dir=args.output_dir,
                     relation=args.relation, conditions=tuple(args.conditions), finetune=not args.no_finetune,
                     max_train_scenes=args.max_train_scenes, max_test_scenes=args.max_test_scenes,
                     head_seeds=tuple(args.head_seeds))
    evaluate(_model_groups(args.models), cfg)
    print(f"wrote {Path(args.output_dir) / 'report.md'} and results.json")
    return 0


def cmd_reproduce(args) -> int:
    from .reproduce import reproduce

    reproduce(args.recipe, args.output_dir, workers=args.workers)
    print(f"report: {Path(args.output_dir) / 'eval' / 'report.md'}")
    return 0


def cmd_fetch_robot(args) -> int:
    from .robot.assets import fetch_panda

    print(f"Panda description at {fetch_panda(force=args.force)}")
    return 0


def cmd_record(args) -> int:
    from .robot.episodes import list_episode_datasets, load_episodes

    if args.name is None:
        print("\n".join(list_episode_datasets()))
        return 0
    ep = load_episodes(args.name, args.version, root=args.root)
    rate = ep.manifest["expert_success_rate"]
    print(f"{ep.root}: {ep.manifest['n_episodes']} {ep.manifest['kind']} episodes"
          + (f", expert success {100 * rate:.1f} %" if rate is not None else ""))
    return 0


def cmd_train_policy(args) -> int:
    from .policies.advae_act import ADVAEACTConfig
    from .policies.training import train_policy
    from .robot.episodes import load_episodes

    ep = load_episodes(args.episodes)
    cfg = ADVAEACTConfig(encoder=None if args.pixels_only else args.encoder, use_relation_embeddings=not args.pixels_only,
                         freeze_encoder=not args.finetune_encoder, act_sees_images=args.pixels_only or args.act_images)
    out = train_policy(ep, cfg, args.output_dir, steps=args.steps, batch_size=args.batch_size, seed=args.seed,
                       successful_only=not args.all_demos, resume=args.resume, checkpoint_every=args.checkpoint_every)
    print(f"policy saved to {out}")
    return 0


def cmd_eval_policy(args) -> int:
    import json

    from .policies.evaluation import PolicyEvalConfig, evaluate_policy
    from .robot.env import TabletopArmEnv

    env = TabletopArmEnv()
    results = []
    for p in args.policy:
        for split in args.split:
            cfg = PolicyEvalConfig(condition=args.condition, split=split, n_layouts=args.layouts, seed=args.seed,
                                   max_steps=args.max_steps, n_videos=args.videos)
            r = evaluate_policy(p, cfg, env=env, output_dir=args.output_dir)
            results.append({k: v for k, v in r.items() if k != "rollouts"})
            reach = r["median_reach_error_m"]
            print(f"{p} [condition {args.condition}, {split} objects, {r['n_rollouts']} layouts]: success "
                  f"{100 * r['success_rate']:.1f} % ± {100 * r['binomial_se']:.1f}; closed on the instructed object "
                  f"{100 * r['closed_on_target_rate']:.1f} %; median reach error "
                  + (f"{100 * reach:.1f} cm" if reach is not None else "- (never closed)")
                  + ("" if r["head_selection_accuracy"] is None else f"; head picked it {100 * r['head_selection_accuracy']:.1f} %"))
            print("  per relation (success" + ("" if r["head_selection_accuracy"] is None else ", head picked it") + "): " + "; ".join(
                f"{rel} {100 * v['success_rate']:.0f} %" + ("" if v["head_selection_accuracy"] is None else f", {100 * v['head_selection_accuracy']:.0f} %")
                for rel, v in r["per_relation"].items()))
    out = Path(args.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "policy_results.json").write_text(json.dumps(results, indent=1))
    print(f"videos, frame strips and per-rollout records in {out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="advae-hub", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    sub.add_parser("doctor", help="versions, render device, and what to install").set_defaults(func=cmd_doctor)
    sub.add_parser("datasets", help="list registered datasets").set_defaults(func=cmd_datasets)
    r = sub.add_parser("render", help="render a registered dataset (resumable, shardable)")
    r.add_argument("name")
    r.add_argument("--version", default=None)
    r.add_argument("--root", default=None, help="dataset directory (default: the advae_hub cache)")
    r.add_argument("--shard", type=_shard, default=(0, 1), metavar="I/N",
                   help="render only chunks c with c %% N == I, as an independent job; then `advae-hub merge NAME`")
    r.set_defaults(func=cmd_render)
    mg = sub.add_parser("merge", help="join the shards of a sharded render (LeRobot aggregate_datasets) and verify it")
    mg.add_argument("name")
    mg.add_argument("--version", default=None)
    mg.add_argument("--root", default=None, help="dataset directory (default: the advae_hub cache)")
    mg.set_defaults(func=cmd_merge)
    s = sub.add_parser("summary", help="load (rendering if needed) a dataset, print and plot a summary")
    s.add_argument("name", nargs="?", default="advae-hub/tabletop-relations-mini")
    s.add_argument("--version", default=None)
    s.add_argument("--root", default=None)
    s.add_argument("--out", default="outputs/summary", help="folder for the summary PNGs")
    s.set_defaults(func=cmd_summary)
    c = sub.add_parser("cards", help="write the registered datasets' cards")
    c.add_argument("--out", default="dataset_cards")
    c.set_defaults(func=cmd_cards)
    for name, helptext in (("train", "train VAE / DVAE / ADVAE"), ("finetune", "continue training a pretrained model on a new dataset")):
        t = sub.add_parser(name, help=helptext)
        if name == "train":
            t.add_argument("--model", choices=["vae", "dvae", "advae"], default="advae")
        else:
            t.add_argument("--from", dest="init_from", required=True, help="directory, Hub repo id or zoo name")
        t.add_argument("--recipe", choices=["quick", "paper"], default="quick")
        t.add_argument("--dataset", default=None if name == "train" else "advae-hub/tabletop-relations-novel")
        t.add_argument("--version", default=None)
        t.add_argument("--output-dir", default=f"outputs/{name}")
        t.add_argument("--seed", type=int, default=0)
        t.add_argument("--epochs", type=int, default=None)
        t.add_argument("--batch-size", type=int, default=None)
        t.add_argument("--max-steps", type=int, default=None)
        t.set_defaults(func=cmd_train if name == "train" else cmd_finetune)
    e = sub.add_parser("eval", help="relation selection, k-NN probes, leakage and t-SNE for trained encoders")
    e.add_argument("--models", nargs="+", required=True, metavar="[LABEL=]SPEC[,SPEC...]",
                   help="zoo names, directories or Hub ids; comma-separated specs under one label are seeds")
    e.add_argument("--dataset", default="advae-hub/tabletop-relations")
    e.add_argument("--version", default=None)
    e.add_argument("--output-dir", default="outputs/eval")
    e.add_argument("--relation", default="top", choices=["left", "right", "top", "bottom"])
    e.add_argument("--conditions", type=int, nargs="+", default=[0, 1, 2], choices=[0, 1, 2])
    e.add_argument("--no-finetune", action="store_true", help="frozen heads only (much faster)")
    e.add_argument("--max-train-scenes", type=int, default=400)
    e.add_argument("--max-test-scenes", type=int, default=600)
    e.add_argument("--head-seeds", type=int, nargs="+", default=[1001, 1002, 1003],
                   help="seeds of the frozen selection heads (the same for every encoder; averaged per encoder)")
    e.set_defaults(func=cmd_eval)
    rp = sub.add_parser("reproduce", help="render -> train (every variant, 5 seeds) -> evaluate, in one command")
    rp.add_argument("--recipe", choices=["quick", "paper"], default="quick")
    rp.add_argument("--output-dir", default="outputs/reproduce")
    rp.add_argument("--workers", type=int, default=None,
                    help="training processes (default: 2 single-thread processes on a CPU-only machine, 1 with a GPU)")
    rp.set_defaults(func=cmd_reproduce)
    fr = sub.add_parser("fetch-robot", help="install the Franka Panda description from its registry wheel (once)")
    fr.add_argument("--force", action="store_true")
    fr.set_defaults(func=cmd_fetch_robot)
    rc = sub.add_parser("record", help="record (or list) robot interaction episode datasets with the scripted expert")
    rc.add_argument("name", nargs="?", help="e.g. advae-hub/tabletop-pick; omit to list")
    rc.add_argument("--version", default=None)
    rc.add_argument("--root", default=None)
    rc.set_defaults(func=cmd_record)
    tp = sub.add_parser("train-policy", help="train the advae_act policy (or its pixels-only baseline) on episodes")
    tp.add_argument("--episodes", default="advae-hub/tabletop-pick")
    tp.add_argument("--encoder", default="advae-tabletop", help="zoo name, directory or Hub id of the pair encoder")
    tp.add_argument("--pixels-only", action="store_true", help="the baseline: ACT on the image and joint state, told the relation as a one-hot")
    tp.add_argument("--finetune-encoder", action="store_true")
    tp.add_argument("--act-images", action="store_true",
                    help="also give ACT the camera image (by default it sees it only through the pair encoder)")
    tp.add_argument("--all-demos", action="store_true", help="also train on the demos in which the expert failed")
    tp.add_argument("--steps", type=int, default=2000)
    tp.add_argument("--batch-size", type=int, default=8)
    tp.add_argument("--seed", type=int, default=0)
    tp.add_argument("--output-dir", default="outputs/policy")
    tp.add_argument("--resume", action=argparse.BooleanOptionalAction, default=True,
                    help="continue an interrupted run from its newest checkpoint in OUTPUT_DIR-training (default); "
                         "--no-resume deletes those checkpoints and starts over")
    tp.add_argument("--checkpoint-every", type=int, default=500, metavar="STEPS",
                    help="steps between checkpoints (one is also written every 300 s)")
    tp.set_defaults(func=cmd_train_policy)
    ep_ = sub.add_parser("eval-policy", help="closed-loop success of saved policies on held-out layouts, by condition")
    ep_.add_argument("--policy", nargs="+", required=True)
    ep_.add_argument("--condition", type=int, default=0, choices=[0, 1, 2], help="Table 2 condition of the object split")
    ep_.add_argument("--split", nargs="+", default=["seen", "unseen"], choices=["seen", "unseen"])
    ep_.add_argument("--layouts", type=int, default=20)
    ep_.add_argument("--max-steps", type=int, default=50)
    ep_.add_argument("--videos", type=int, default=2, help="rollouts saved as MP4 per policy and split")
    ep_.add_argument("--seed", type=int, default=1000)
    ep_.add_argument("--output-dir", default="outputs/eval-policy")
    ep_.set_defaults(func=cmd_eval_policy)
    z = sub.add_parser("zoo", help="list, build (train and install locally) or push zoo models")
    z.add_argument("action", choices=["list", "build", "push"])
    z.add_argument("name", nargs="?")
    z.add_argument("--seed", type=int, default=0)
    z.add_argument("--repo-id", default=None)
    z.set_defaults(func=cmd_zoo)
    args = p.parse_args(argv)
    # LeRobot logs every aggregation step on the root logger; keep ours at INFO and theirs at WARNING.
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    logging.getLogger("advae_hub").setLevel(logging.INFO)
    from .data.writer import DatasetIntegrityError
    from .models._hub import PretrainedLoadError
    from .robot.assets import RobotAssetsMissing
    from .sim.device import RenderDeviceError

    try:
        return args.func(args)
    except (RenderDeviceError, DatasetIntegrityError, PretrainedLoadError, RobotAssetsMissing, KeyError, ValueError, RuntimeError) as e:
        msg = e.args[0] if isinstance(e, KeyError) and e.args else e
        print(f"advae-hub {args.command}: error: {msg}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
