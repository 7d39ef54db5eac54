"""Weights shipped with the package: a zoo name resolves to them offline, through huggingface_hub's own cache
lookup, without training; they are the reference build bit for bit, and they reproduce the figures their entry
records."""

import shutil

import pytest
import torch

from advae_hub import ADVAE
from advae_hub.eval import measure_zoo_metrics
from advae_hub.models import zoo
from advae_hub.models._hub import resolve_pretrained

SHIPPED = zoo.shipped_models()


def test_the_default_encoder_the_paper_faithful_one_and_the_smoke_test_entry_ship():
    assert {"advae-tabletop", "advae-paper-tabletop", "test-advae-tiny"} <= set(SHIPPED)
    for name in zoo.list_models():  # an entry with a digest ships its weights, and only such an entry
        assert (name in SHIPPED) == bool(zoo.get_zoo_entry(name).weights_sha256), name


@pytest.mark.parametrize("name", SHIPPED)
def test_a_shipped_entry_loads_offline_without_building(name, capsys):
    entry = zoo.get_zoo_entry(name)
    shutil.rmtree(zoo.installed_path(name), ignore_errors=True)  # no local build stands in front of it
    path = resolve_pretrained(name, build=False)  # build=False: a miss would raise, never train
    assert path.is_relative_to(zoo.SHIPPED_WEIGHTS) and path.parent.name == "snapshots"
    assert zoo.file_sha256(path / "model.safetensors") == entry.weights_sha256  # the reference build, bit for bit
    m = ADVAE.from_pretrained(name, local_files_only=True)
    assert "building" not in capsys.readouterr().out
    assert (
        m.config.hidden_dims == entry.config.hidden_dims
        and m.config.independence_weight == entry.config.independence_weight
    )
    for k, v in entry.metrics.items():  # its card's figures are the entry's (which keep 4 decimals)
        assert m.config.metrics[k] == pytest.approx(v, abs=5e-5), k
    assert not zoo.installed_path(name).exists()  # loading installs nothing


def test_a_local_build_takes_precedence_and_force_download_skips_the_shipped_weights(tmp_path):
    name = "test-advae-tiny"
    shipped = resolve_pretrained(name, build=False)
    m = ADVAE.from_pretrained(shipped)
    with torch.no_grad():
        next(m.parameters()).add_(1.0)
    installed = m.save_pretrained(zoo.installed_path(name))
    try:
        assert resolve_pretrained(name, build=False) == installed
    finally:
        shutil.rmtree(installed)
    from advae_hub.models._hub import PretrainedLoadError

    with pytest.raises(PretrainedLoadError, match="never builds"):  # force_download asks the (unreachable) Hub
        resolve_pretrained(name, build=False, force_download=True)


def test_ship_writes_the_hub_cache_layout_that_snapshot_download_reads(tmp_path, monkeypatch):
    src = resolve_pretrained("test-advae-tiny", build=False)
    monkeypatch.setattr(zoo, "SHIPPED_WEIGHTS", tmp_path / "weights")
    assert zoo.shipped_path("test-advae-tiny") is None  # nothing in the new folder yet
    snapshot = zoo.ship("test-advae-tiny", src)
    assert zoo.shipped_path("test-advae-tiny") == snapshot
    assert (snapshot.parent.parent / "refs" / "main").read_text() == snapshot.name and len(snapshot.name) == 40
    assert zoo.file_sha256(snapshot / "model.safetensors") == zoo.file_sha256(src / "model.safetensors")
    (tmp_path / "partial").mkdir()
    with pytest.raises(FileNotFoundError, match="lacks"):
        zoo.ship("test-advae-tiny", tmp_path / "partial")


@pytest.mark.slow
@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_weights_reproduce_their_check_figures(name, val):
    entry = zoo.get_zoo_entry(name)
    m = ADVAE.from_pretrained(resolve_pretrained(name, build=False))
    got = measure_zoo_metrics(name, m, progress=False, dataset=zoo.CHECK_DATASET, precision="fp32")
    assert got["eval_dataset"] == entry.check_metrics["eval_dataset"] == zoo.CHECK_DATASET
    for k in ("selection_c0", "selection_c1", "selection_c2", "knn_identity", "mlp_identity", "relation_probe"):
        # The same weights, measured in fp32: only the reduction order of the heads' and attackers' kernels moves
        # these, by up to 4.5 points across kinds and thread counts for the smoke-test entry's build
        # (reports/machine-kinds/README.md); 6 points covers it.
        assert got[k] == pytest.approx(entry.check_metrics[k], abs=0.06), k


def test_zoo_list_says_which_entries_ship(capsys):
    from advae_hub.cli import main

    assert main(["zoo", "list"]) == 0
    lines = {
        line.split()[0]: line for line in capsys.readouterr().out.splitlines() if line and not line.startswith(" ")
    }
    for name in zoo.list_models():
        assert ("[shipped]" in lines[name]) == (name in SHIPPED), lines[name]
