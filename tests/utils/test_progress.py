"""Quiet by default: LeRobot's, datasets' and huggingface_hub's own progress bars are hidden under ours."""

import pytest

from advae_hub.data.registry import DatasetEntry
from advae_hub.data.writer import render_dataset
from advae_hub.utils.progress import VERBOSE_ENV, quiet_libraries, resolve_verbose

from ..helpers import tiny_recipe

LIBRARY_PHRASES = ("Copy data and videos", "Generating train split", "Map:", "Validate all meta data")


def _render_and_load(root, renderer) -> None:
    import advae_hub

    recipe = tiny_recipe(n_scenes=4, chunk_size=2)  # two chunks: LeRobot's aggregate_datasets runs too
    path = render_dataset(recipe, root=root, renderer=renderer, progress=True)
    ds = advae_hub.TabletopRelations(path, DatasetEntry(recipe, None))
    assert len(ds.lerobot) == 4  # LeRobot reads the parquet files (datasets' "Generating train split")


def test_library_bars_are_hidden_by_default_and_shown_when_verbose(tmp_path, renderer, capfd, monkeypatch):
    monkeypatch.delenv(VERBOSE_ENV, raising=False)
    _render_and_load(tmp_path / "quiet", renderer)
    quiet = capfd.readouterr().err
    assert "render test-tiny@v1.0" in quiet  # our own bar stays
    assert not [p for p in LIBRARY_PHRASES if p in quiet], quiet[-2000:]
    monkeypatch.setenv(VERBOSE_ENV, "1")
    _render_and_load(tmp_path / "verbose", renderer)
    loud = capfd.readouterr().err
    assert "render test-tiny@v1.0" in loud
    assert [p for p in LIBRARY_PHRASES if p in loud] == list(LIBRARY_PHRASES), loud[-2000:]


def test_quiet_libraries_restores_every_switch(monkeypatch):
    import importlib
    import sys

    import lerobot.datasets.aggregate as aggregate
    from lerobot.utils.utils import SuppressProgressBars

    dbars = importlib.import_module("datasets.utils.tqdm")  # the module (datasets.utils.tqdm is also a class)
    hbars = importlib.import_module("huggingface_hub.utils.tqdm")
    monkeypatch.delenv(VERBOSE_ENV, raising=False)
    was_disabled = dbars.are_progress_bars_disabled()
    before = (dbars.are_progress_bars_disabled, dict(hbars.progress_bar_states), aggregate.tqdm)
    with quiet_libraries() as verbose:
        assert verbose is False
        assert dbars.are_progress_bars_disabled() and hbars.are_progress_bars_disabled()
        assert aggregate.tqdm.tqdm(range(3), file=sys.stderr).disable
        with SuppressProgressBars():  # LeRobot's reads: they re-enable datasets' bars on exit ...
            pass
        assert dbars.are_progress_bars_disabled()  # ... which does not undo ours
    assert (dbars.are_progress_bars_disabled, dict(hbars.progress_bar_states), aggregate.tqdm) == before
    if was_disabled:
        dbars.disable_progress_bars()  # undo what SuppressProgressBars did
    with quiet_libraries(verbose=True) as verbose:
        assert verbose is True and aggregate.tqdm is before[2] and dict(hbars.progress_bar_states) == before[1]


@pytest.mark.parametrize("env, arg, want", [(None, None, False), ("1", None, True), ("0", None, False),
                                            ("1", False, False), (None, True, True), ("true", None, True)])
def test_verbose_switch(env, arg, want, monkeypatch):
    if env is None:
        monkeypatch.delenv(VERBOSE_ENV, raising=False)
    else:
        monkeypatch.setenv(VERBOSE_ENV, env)
    assert resolve_verbose(arg) is want
