import json
import os
import shutil
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file, save_file

import advae_hub
from advae_hub import ADVAE, DVAE, VAE, PretrainedLoadError

SMALL = dict(hidden_dims=(8, 16, 16, 32, 32), latent_dim=16)


def test_paper_architecture_sizes():
    m = ADVAE()
    enc = sum(p.numel() for p in m.object_encoder.parameters())
    assert enc == 2_095_104  # 5 convs 3-32-64-128-256-512 + BN, linear to 2 x 128
    convs = [l for l in m.pair_encoder.features if isinstance(l, torch.nn.Conv2d)]
    assert [(c.in_channels, c.out_channels, c.kernel_size, c.stride, c.padding) for c in convs] == [
        (3, 32, (3, 3), (2, 2), (1, 1)), (32, 64, (3, 3), (2, 2), (1, 1)), (64, 128, (3, 3), (2, 2), (1, 1)),
        (128, 256, (3, 3), (2, 2), (1, 1)), (256, 512, (3, 3), (2, 2), (1, 1)),
    ]
    assert m.pair_decoder.fc.in_features == 3 * 128  # DVAE-style conditioning on e_i, e_j
    assert VAE().pair_decoder.fc.in_features == 128 and not hasattr(VAE(), "adversary")
    assert m.adversary.net[-2].out_channels == 6  # d_psi regenerates o_i and o_j


def test_embed_and_reconstruct_shapes():
    m = DVAE(**SMALL).eval()
    x = torch.rand(5, 3, 64, 64)
    assert m.embed_objects(x).shape == (5, 16) and m.embed_pairs(x).shape == (5, 16)
    assert torch.equal(m.embed_pairs(x), m.embed_pairs(x))  # the mean, deterministic
    rec = m.reconstruct(x, x, x)
    assert rec["recon_pair"].shape == (5, 3, 64, 64) and rec["recon_objects"].shape == (10, 3, 64, 64)
    assert m.transforms().size == 64


@pytest.mark.parametrize(
    "x, err, match",
    [
        (torch.rand(3, 64, 64), ValueError, "batch dimension"),
        (torch.rand(2, 64, 64, 3), ValueError, "channels last"),
        (torch.rand(2, 3, 32, 32), ValueError, r"\(B, 3, 64, 64\)"),
        ((torch.rand(2, 3, 64, 64) * 255).to(torch.uint8), TypeError, "255"),
        (torch.rand(2, 3, 64, 64) * 255, ValueError, r"\[0, 1\]"),
        (torch.full((2, 3, 64, 64), float("nan")), ValueError, "NaN"),
        (torch.rand(2, 3, 64, 64).numpy(), TypeError, "torch.Tensor"),
    ],
)
def test_bad_inputs_are_named(x, err, match):
    with pytest.raises(err, match=match):
        VAE(**SMALL).eval().embed_pairs(x)


def test_save_and_load_round_trip(tmp_path):
    torch.manual_seed(0)
    m = ADVAE(**SMALL).eval()
    m.config.metrics = {"final_vae": 0.0123}
    d = m.save_pretrained(tmp_path / "m")
    assert sorted(p.name for p in d.iterdir()) == ["README.md", "config.json", "model.safetensors"]
    assert "final_vae" in (d / "README.md").read_text() and "library_name: advae_hub" in (d / "README.md").read_text()
    back = ADVAE.from_pretrained(d)
    assert not back.training
    x = torch.rand(3, 3, 64, 64)
    assert torch.equal(back.embed_pairs(x), m.embed_pairs(x))
    assert type(advae_hub.load_model(d)) is ADVAE


def test_load_errors_name_the_problem(tmp_path):
    d = ADVAE(**SMALL).save_pretrained(tmp_path / "good")
    with pytest.raises(PretrainedLoadError, match="ADVAE.from_pretrained"):
        VAE.from_pretrained(d)
    miss = shutil.copytree(d, tmp_path / "nocfg")
    (miss / "config.json").unlink()
    with pytest.raises(PretrainedLoadError, match="missing config.json"):
        ADVAE.from_pretrained(miss)
    pickled = shutil.copytree(d, tmp_path / "pickled")
    (pickled / "model.safetensors").rename(pickled / "pytorch_model.bin")
    with pytest.raises(PretrainedLoadError, match="never loaded"):
        ADVAE.from_pretrained(pickled)
    shapes = shutil.copytree(d, tmp_path / "shapes")
    cfg = json.loads((shapes / "config.json").read_text())
    cfg["latent_dim"] = 32
    (shapes / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(PretrainedLoadError, match="wrong shapes"):
        ADVAE.from_pretrained(shapes)
    keys = shutil.copytree(d, tmp_path / "keys")
    sd = load_file(str(keys / "model.safetensors"))
    sd.pop("adversary.fc.weight")
    save_file(sd, str(keys / "model.safetensors"))
    with pytest.raises(PretrainedLoadError, match="missing tensors"):
        ADVAE.from_pretrained(keys)
    junk = shutil.copytree(d, tmp_path / "junk")
    (junk / "model.safetensors").write_bytes(b"not a safetensors file")
    with pytest.raises(PretrainedLoadError, match="not a readable safetensors"):
        ADVAE.from_pretrained(junk)
    bad_cfg = shutil.copytree(d, tmp_path / "badcfg")
    (bad_cfg / "config.json").write_text(json.dumps({**cfg, "latent_dim": 16, "model_type": "gan"}))
    with pytest.raises(PretrainedLoadError, match="model_type"):
        ADVAE.from_pretrained(bad_cfg)


def test_hub_repo_id_resolves_from_offline_cache(tmp_path):
    """A Hub repo id with a revision, resolved by huggingface_hub from its cache with HF_HUB_OFFLINE=1."""
    assert os.environ.get("HF_HUB_OFFLINE") == "1"
    m = DVAE(**SMALL).eval()
    src = m.save_pretrained(tmp_path / "src")
    # the layout huggingface_hub writes when it downloads advae-hub/dvae-test at tag v1 (commit abc...)
    commit = "a" * 40
    repo = tmp_path / "hf" / "models--advae-hub--dvae-test"
    snap = repo / "snapshots" / commit
    snap.mkdir(parents=True)
    for f in src.iterdir():
        shutil.copy(f, snap / f.name)
    (repo / "refs").mkdir()
    (repo / "refs" / "v1").write_text(commit)
    back = DVAE.from_pretrained("advae-hub/dvae-test", revision="v1", cache_dir=str(tmp_path / "hf"))
    x = torch.rand(2, 3, 64, 64)
    assert torch.equal(back.embed_pairs(x), m.embed_pairs(x))
    with pytest.raises(PretrainedLoadError, match="could not resolve"):
        DVAE.from_pretrained("advae-hub/dvae-test", revision="v2", cache_dir=str(tmp_path / "hf"))


def test_zoo_registry_and_unbuilt_entry_message():
    names = advae_hub.list_models()
    assert {"advae-tabletop", "dvae-tabletop", "vae-tabletop", "random-init"} <= set(names)
    from advae_hub.models.zoo import get_zoo_entry

    e = get_zoo_entry("advae-tabletop")
    assert e.config.model_type == "advae" and e.recipe == "quick" and e.hub_repo_id and e.transforms.size == 64
    with pytest.raises(PretrainedLoadError, match="zoo build advae-tabletop"):
        ADVAE.from_pretrained("advae-tabletop")


def test_push_to_hub_offline_fails_clearly():
    with pytest.raises(RuntimeError, match="HF_HUB_OFFLINE"):
        VAE(**SMALL).push_to_hub("someone/x")
