"""advae_hub.data.sharded: a render fanned out as shards on Ray, merged, is the pinned dataset."""

import pytest

import advae_hub
from advae_hub.cli import main
from advae_hub.data import schema
from advae_hub.data.sharded import render_shards
from advae_hub.data.writer import read_geometry

from ..helpers import MINI


@pytest.mark.slow
def test_mini_as_ray_shards_matches_its_pinned_checksum(ray_cluster, tmp_path):
    # 2 shards of the mini set's 6 chunks: each Ray worker compiles its renderer once (10-25 s), in parallel.
    path = render_shards(MINI, root=tmp_path / "mini", shards=2, executor="ray", progress=False)
    ds = advae_hub.TabletopRelations(path, advae_hub.get_dataset_entry(MINI))
    pinned = advae_hub.get_dataset_entry(MINI).checksum
    assert ds.manifest["checksum"] == pinned == schema.geometry_checksum(read_geometry(path))
    assert not (tmp_path / "mini.build").exists()
    assert render_shards(MINI, root=tmp_path / "mini", shards=2, executor="ray") == path  # finished: nothing to do


def test_render_cli_refuses_mixed_shard_options(capsys):
    assert main(["render", MINI, "--shard", "0/2", "--shards", "2"]) == 2
    assert "not both" in capsys.readouterr().err
    assert main(["render", MINI, "--executor", "ray"]) == 2
    assert "--shards N" in capsys.readouterr().err
    assert main(["render", MINI, "--shards", "2", "--address", "auto"]) == 2
    assert "--executor ray" in capsys.readouterr().err
