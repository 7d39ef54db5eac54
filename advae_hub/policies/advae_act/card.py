"""The model card (README.md) of a saved ``advae_act`` policy: what it is, the pair encoder it uses, the
demonstrations and the training it had, and how to evaluate it (``advae-hub eval-policy``, ``lerobot-eval``).

LeRobot writes a card only when ``lerobot-train`` pushes a policy to the Hub, from a template about real robots;
``ADVAEACTPolicy.save_pretrained`` writes this one with every save (and a push uploads it).
"""

from __future__ import annotations

from huggingface_hub import ModelCard, ModelCardData

TAGS = ("advae_act", "advae_hub", "lerobot", "robotics", "spatial-relations")


def _what(config) -> str:
    if not config.relation_pathway:
        told = (
            " It is told the instructed relation as a one-hot environment state."
            if config.instruct_pixels_only
            else " It is not told the instruction."
        )
        stream = {
            "resnet18": "LeRobot's ResNet18 (frozen batch-norm, random initialisation)",
            "resnet18-bn": "a ResNet18 with trainable batch-norm (random initialisation)",
            "encoder": "the conv stack of the pair encoder below, on the whole frame",
        }[config.pixels_backbone]
        return (
            "The pixels-only baseline of advae_hub's relation policy: plain ACT (action chunking with "
            f"transformers) on the camera image, through {stream}, and the joint state.{told}"
        )
    pick = {
        "head": "a relation-selection head picks the object the instruction names from",
        "oracle": "the instructed object itself (an oracle: the environment supplies it) stands in for a pick among",
    }[config.object_selection]
    features = (
        "the pair embeddings e_ij of the scene's reference-object pairs"
        if config.pair_features == "encoder_embedding"
        else "the reference-to-object box displacements (no encoder)"
    )
    return (
        f"An advae_hub relation policy: ACT (action chunking with transformers) acting on the joint state and "
        f"one object of the scene, where {pick} {features}; ACT reads the selected object's box"
        + (" and its pair features" if config.act_reads_pair_features else "")
        + (", and the camera image through its own ResNet18" if config.act_sees_images else "")
        + "."
    )


def encoder_line(config) -> str:
    """What the card says of the pair encoder: its name (zoo name, directory or Hub id) and architecture."""
    arch = config.encoder_arch or {}
    if not config.relation_pathway and config.pixels_backbone != "encoder":
        return "none (the pixels-only baseline reads no pair encoder)"
    if config.relation_pathway and config.pair_features != "encoder_embedding":
        return "none (the head scores box displacements)"
    name = f"`{config.encoder}`" if config.encoder else "the pair encoder saved in this checkpoint"
    shape = (
        (f" ({arch['latent_dim']}-d pair embeddings, convs {list(arch['hidden_dims'])}, {arch['image_size']} px crops)")
        if arch
        else ""
    )
    how = "frozen" if config.freeze_encoder else "fine-tuned with the policy"
    return f"{name}{shape}, {how}"


def selection_line(config) -> str:
    """What the card says of the object selection: ``object_selection`` on which ``pair_features``, ACT's input
    and whether the pick is held."""
    if not config.relation_pathway:
        return "`none` (the pixels-only baseline: no relation pathway)"
    held = "the first pick held for the episode" if config.hold_selection else "a new pick every action chunk"
    return (
        f"`{config.object_selection}` on `{config.pair_features}` pair features, ACT input `{config.act_input}`, "
        + held
    )


def policy_card(
    config,
    *,
    episodes: str | None = None,
    demos: int | None = None,
    frames: int | None = None,
    steps: int | None = None,
    batch_size: int | None = None,
    seed: int | None = None,
    lr_schedule: str | None = None,
    license: str | None = None,
    tags=None,
) -> ModelCard:
    """The card of a policy with ``config`` (an ``ADVAEACTConfig``), trained on ``episodes`` (``NAME@VERSION``:
    ``demos`` demonstrations, ``frames`` frames) for ``steps`` steps of ``batch_size``; unknown settings are
    left out."""
    dataset = episodes.split("@")[0] if episodes else None
    data = ModelCardData(
        license=license or config.license or "apache-2.0",
        library_name="lerobot",
        pipeline_tag="robotics",
        tags=sorted(set(TAGS) | set(tags or config.tags or [])),
        datasets=[dataset] if dataset else None,
    )
    where = config.repo_id or "<this directory or Hub repo>"
    demo_text = f"`{episodes}`" if episodes else "not recorded with this save"
    if demos is not None:
        demo_text += f", {demos} demonstrations" + (f" ({frames} frames)" if frames is not None else "")
    settings = [
        ("training steps", steps),
        ("batch size", batch_size),
        ("seed", seed),
        ("learning rate schedule", lr_schedule),
        ("AdamW learning rate", config.optimizer_lr),
        ("action chunk", f"{config.chunk_size} steps, {config.n_action_steps} executed"),
    ]
    rows = "\n".join(f"| {k} | {v} |" for k, v in settings if v is not None)
    features = "\n".join(
        f"| `{k}` | {f.type.value} | {tuple(f.shape)} |"
        for k, f in {**config.input_features, **config.output_features}.items()
    )
    text = f"""# advae_act policy

{_what(config)}

- **pair encoder:** {encoder_line(config)}
- **object selection:** {selection_line(config)}
- **demonstrations:** {demo_text}
- **camera:** {f"`{config.image_key}` (the pair crops are cut from it)" if config.image_key else "read by ACT's image stream"}

## Training

| setting | value |
|---|---|
{rows}

## Inputs and outputs

| feature | type | shape |
|---|---|---|
{features or "| (set when the policy is built from a dataset) | | |"}

## Evaluate

On held-out pick tasks of the advae_hub tabletop arm (Table 2 condition, seen or unseen objects):

```bash
advae-hub eval-policy --policy {where} --condition 1 --split unseen --layouts 20
lerobot-eval --env.type=advae_tabletop --env.condition=1 --env.split=unseen --env.episode_length=50 \\
  --policy.path={where} --eval.n_episodes=16 --eval.batch_size=1 --seed=0 --output_dir=outputs/lerobot-eval
```

`lerobot-eval` needs the `lerobot_env_advae_tabletop` and `lerobot_policy_advae_act` plugins (advae_hub's
`plugins/`). From Python: `policy, pre, post = advae_hub.policies.training.load_policy("{where}")`.
"""
    return ModelCard(f"---\n{data.to_yaml()}\n---\n\n{text}")
