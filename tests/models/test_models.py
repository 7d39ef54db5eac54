import json
import os
import shutil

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
    convs = [layer for layer in m.pair_encoder.features if isinstance(layer, torch.nn.Conv2d)]
    assert [(c.in_channels, c.out_channels, c.kernel_size, c.stride, c.padding) for c in convs] == [
        (3, 32, (3, 3), (2, 2), (1, 1)),
        (32, 64, (3, 3), (2, 2), (1, 1)),
        (64, 128, (3, 3), (2, 2), (1, 1)),
        (128, 256, (3, 3), (2, 2), (1, 1)),
        (256, 512, (3, 3), (2, 2), (1, 1)),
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


def test_model_card_carries_the_metrics_in_its_model_index(tmp_path):
    """A zoo build's metrics (training losses, the evaluation figures on its eval dataset, and text entries)
    saved with the model read back from its README.md through huggingface_hub as ``eval_results``."""
    from huggingface_hub import ModelCard

    from advae_hub.models.zoo import REFERENCE_METRICS

    m = ADVAE(dataset="advae-hub/tabletop-relations-mini", dataset_version="v1.0", recipe="quick", **SMALL).eval()
    figures = dict(REFERENCE_METRICS["advae-hsic-tabletop"], final_kld=0.25)
    m.config.metrics = {
        **figures,
        "epochs": 10,
        "train_precision": "bf16",
        "train_cpu_kind": "x86-avx512bf16",
        "eval_dataset": "advae-hub/tabletop-relations",
    }
    d = m.save_pretrained(tmp_path / "m")
    card = ModelCard.load(d / "README.md")
    results = {r.metric_name: r for r in card.data.eval_results}
    numbers = {k: v for k, v in figures.items() if k != "train_samples_per_s"}  # a throughput is no result
    assert {k: r.metric_value for k, r in results.items()} == numbers
    assert {(r.dataset_type, r.dataset_split) for k, r in results.items() if k.startswith("final_")} == {
        ("advae-hub/tabletop-relations-mini", "train")
    }
    assert {
        (r.dataset_type, r.dataset_split, r.metric_type) for k, r in results.items() if k.startswith("selection_c")
    } == {("advae-hub/tabletop-relations", "test", "accuracy")}
    assert card.data.model_name.startswith("ADVAE relation encoder") and card.data.datasets == [
        "advae-hub/tabletop-relations-mini"
    ]
    assert (
        "| train_cpu_kind | x86-avx512bf16 |" in card.text and "| epochs | 10 |" in card.text
    )  # text entries: the card's text
    no_eval = ADVAE(**SMALL).eval()
    no_eval.config.metrics = {"selection_c0": 0.9}  # where it was measured is unknown: text only
    assert ModelCard.load(no_eval.save_pretrained(tmp_path / "n") / "README.md").data.eval_results is None


@pytest.mark.parametrize(
    "x, err, match",
    [
        (torch.rand(3, 64, 64), ValueError, "batch dimension"),
        (torch.rand(2, 64, 64, 3), ValueError, "channels last"),
        (torch.rand(2, 3, 32, 32), ValueError, r"\(B, 3, 64, 64\)"),
        ((torch.rand(2, 3, 64, 64) * 255).to(torch.uint8), TypeError, "255"),
        (torch.rand(2, 3, 64, 64) * 255, ValueError, r"\[0, 1\]"),
        (torch.rand(2, 3, 64, 64, dtype=torch.float64), TypeError, r"float64 .*convert with pair_images\.float\(\)"),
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
    from advae_hub.models.zoo import installed_path

    # dvae-tabletop ships no weights: the session's cache is empty and the Hub is unreachable
    assert not installed_path("dvae-tabletop").exists() and "dvae-tabletop" not in advae_hub.models.zoo.shipped_models()
    with pytest.raises(PretrainedLoadError, match="local_files_only=True never builds.*zoo build dvae-tabletop"):
        DVAE.from_pretrained("dvae-tabletop", local_files_only=True)
    assert not installed_path("dvae-tabletop").exists()  # and nothing was built


def test_mistyped_zoo_name_suggests_the_closest():
    with pytest.raises(PretrainedLoadError, match="did you mean 'advae-tabletop'"):
        ADVAE.from_pretrained("advae-tabletp")
    with pytest.raises(KeyError, match="did you mean 'advae-tabletop'"):
        advae_hub.models.get_zoo_entry("advae-tabletp")


def test_zoo_name_missing_everywhere_is_built_from_its_recipe(mini, capsys):
    """cache -> Hub -> build, as load_dataset does; the build is the registered recipe's, announced in one line."""
    from advae_hub.models.zoo import ZooEntry, register_zoo_model

    register_zoo_model(
        ZooEntry(
            name="test-build-on-miss",
            config=advae_hub.ADVAEConfig(model_type="dvae", **SMALL),
            recipe=None,
            dataset="advae-hub/tabletop-relations-mini",
            dataset_version="v1.0",
            hub_repo_id="advae-hub/test-build-on-miss",
        ),
        overwrite=True,
    )
    with pytest.raises(PretrainedLoadError, match="never builds"):
        DVAE.from_pretrained("test-build-on-miss", build=False)
    m = DVAE.from_pretrained("test-build-on-miss")
    notice = capsys.readouterr().out
    assert "test-build-on-miss is not cached and the Hub is unreachable; building it" in notice
    installed = advae_hub.models.zoo.installed_path("test-build-on-miss")
    assert (installed / "model.safetensors").is_file() and m.config.metrics["calibration_pairs"] > 0
    again = DVAE.from_pretrained("test-build-on-miss", local_files_only=True)  # now cached: no second build
    assert capsys.readouterr().out == ""
    x = torch.rand(2, 3, 64, 64)
    assert torch.equal(again.embed_pairs(x), m.embed_pairs(x))


def test_crop_preprocessing_is_saved_and_returned(tmp_path):
    from advae_hub import CropConfig

    crop = CropConfig(size=64, margin_px=5.0, keep_aspect=True)
    m = ADVAE(crop=crop, **SMALL)
    d = m.save_pretrained(tmp_path / "m")
    assert json.loads((d / "config.json").read_text())["crop"] == {"size": 64, "margin_px": 5.0, "keep_aspect": True}
    assert ADVAE.from_pretrained(d).transforms() == crop
    assert "margin 5.0 px, letterboxed" in (d / "README.md").read_text()
    with pytest.raises(ValueError, match="crop.size 32 must equal image_size 64"):
        ADVAE(crop=CropConfig(size=32), **SMALL)


def test_push_to_hub_uploads_through_huggingface_hub_and_loads_back_from_its_cache(tmp_path, monkeypatch):
    """huggingface_hub's upload calls are redirected to a local folder laid out as its cache; the model then
    loads back through that cache, offline, with the model card's metadata intact."""
    import huggingface_hub
    from huggingface_hub import HfApi, ModelCard, constants

    cache = tmp_path / "hf"
    commit = "b" * 40
    calls = {}

    def create_repo(self, repo_id, **kw):
        calls["create_repo"] = repo_id
        return huggingface_hub.RepoUrl(f"https://huggingface.co/{repo_id}")

    def upload_folder(self, *, repo_id, folder_path, commit_message=None, revision=None, **kw):
        calls["upload_folder"] = (repo_id, commit_message)
        repo = cache / f"models--{repo_id.replace('/', '--')}"
        shutil.copytree(folder_path, repo / "snapshots" / commit)
        (repo / "refs").mkdir(parents=True)
        (repo / "refs" / (revision or "main")).write_text(commit)
        return f"https://huggingface.co/{repo_id}/commit/{commit}"

    monkeypatch.setattr(HfApi, "create_repo", create_repo)
    monkeypatch.setattr(HfApi, "upload_folder", upload_folder)
    monkeypatch.setattr(constants, "HF_HUB_OFFLINE", False)
    m = DVAE(**SMALL).eval()
    url = m.push_to_hub("someone/dvae-small", commit_message="first")
    assert url.endswith(commit) and calls == {
        "create_repo": "someone/dvae-small",
        "upload_folder": ("someone/dvae-small", "first"),
    }
    monkeypatch.setattr(constants, "HF_HUB_OFFLINE", True)
    back = DVAE.from_pretrained("someone/dvae-small", cache_dir=str(cache), local_files_only=True)
    x = torch.rand(2, 3, 64, 64)
    assert torch.equal(back.embed_pairs(x), m.embed_pairs(x))
    card = ModelCard.load(cache / "models--someone--dvae-small" / "snapshots" / commit / "README.md")
    assert card.data.library_name == "advae_hub" and "pytorch_model_hub_mixin" in card.data.tags
    assert card.data.license == "apache-2.0"


def test_push_to_hub_offline_fails_clearly():
    with pytest.raises(RuntimeError, match="HF_HUB_OFFLINE"):
        VAE(**SMALL).push_to_hub("someone/x")
