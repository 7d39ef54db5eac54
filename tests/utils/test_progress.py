"""Quiet by default: LeRobot's, datasets' and huggingface_hub's own progress bars are hidden under ours, and ours
write a few lines, not a frame every 0.1 s, where stderr is not a terminal."""

import fcntl
import os
import pty
import re
import struct
import sys
import termios
import threading
import time

import pytest

from advae_hub.data.registry import DatasetEntry
from advae_hub.data.writer import render_dataset
from advae_hub.utils.progress import (
    LOG_INTERVAL_S,
    PROGRESS_ENV,
    VERBOSE_ENV,
    bars_redraw,
    quiet_libraries,
    resolve_verbose,
)

from ..helpers import MINI, tiny_recipe

LIBRARY_PHRASES = ("Copy data and videos", "Generating train split", "Map:", "Validate all meta data")


def _render_and_load(root, renderer) -> None:
    import advae_hub

    recipe = tiny_recipe(n_scenes=4, chunk_size=2)  # two chunks: LeRobot's aggregate_datasets runs too
    path = render_dataset(recipe, root=root, renderer=renderer, progress=True)
    ds = advae_hub.TabletopRelations(path, DatasetEntry(recipe, None))
    assert len(ds.lerobot) == 4  # LeRobot reads the parquet files (datasets' "Generating train split")


@pytest.mark.slow  # renders twice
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


@pytest.mark.parametrize(
    "env, arg, want",
    [
        (None, None, False),
        ("1", None, True),
        ("0", None, False),
        ("1", False, False),
        (None, True, True),
        ("true", None, True),
    ],
)
def test_verbose_switch(env, arg, want, monkeypatch):
    if env is None:
        monkeypatch.delenv(VERBOSE_ENV, raising=False)
    else:
        monkeypatch.setenv(VERBOSE_ENV, env)
    assert resolve_verbose(arg) is want


# --- our own bars: redrawn on a terminal, a few lines in a log --------------------------------------------

N_LAYOUTS = 1000  # check_layouts draws ~3 ms a scene: a bar of a few seconds, ~40 frames at tqdm's 0.1 s


def _check_layouts_to(stream, monkeypatch) -> float:
    """Run a real advae_hub loop with its bar on ``stream`` as stderr; the seconds it took."""
    from advae_hub.data.registry import get_dataset_entry
    from advae_hub.sim.layout import check_layouts

    monkeypatch.delenv(PROGRESS_ENV, raising=False)
    for name in ("TQDM_MININTERVAL", "TQDM_MAXINTERVAL"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setattr(sys, "stderr", stream)
    t0 = time.monotonic()
    check_layouts(get_dataset_entry(MINI).recipe.scene, 0, range(N_LAYOUTS), progress=True)
    return time.monotonic() - t0


def test_bars_write_a_few_lines_to_a_log(tmp_path, monkeypatch):
    log = tmp_path / "stderr.log"
    with open(log, "w") as f:
        elapsed = _check_layouts_to(f, monkeypatch)
    text = log.read_text()
    frames = [line for line in re.split(r"[\r\n]", text) if "check layouts" in line]
    assert "\r" not in text and text.endswith("\n")  # plain lines
    assert 2 <= len(frames) <= 2 + elapsed / LOG_INTERVAL_S, (elapsed, frames)  # the start, the end, one per interval
    assert f"{N_LAYOUTS}/{N_LAYOUTS}" in frames[-1]  # a log keeps how the stage ended (the bar has leave=False)


def test_bars_redraw_on_a_terminal(monkeypatch):
    master, replica = pty.openpty()
    fcntl.ioctl(replica, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))  # a new pty is 0 columns wide
    received = []

    def drain():
        while True:
            try:
                chunk = os.read(master, 65536)
            except OSError:  # EIO: the terminal's other end is closed
                return
            if not chunk:
                return
            received.append(chunk)

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    with os.fdopen(replica, "w") as tty:
        assert bars_redraw(tty)
        elapsed = _check_layouts_to(tty, monkeypatch)
    reader.join(timeout=30)
    os.close(master)
    text = b"".join(received).decode(errors="replace")
    frames = text.count("check layouts")
    assert frames >= min(10, elapsed / 0.2) and "\r" in text, (elapsed, text[-500:])  # redrawn in place, often


@pytest.mark.parametrize(
    "env, tty, want", [(None, False, False), (None, True, True), ("tty", False, True), ("log", True, False)]
)
def test_progress_switch(env, tty, want, monkeypatch):
    if env is None:
        monkeypatch.delenv(PROGRESS_ENV, raising=False)
    else:
        monkeypatch.setenv(PROGRESS_ENV, env)
    stream = type("Stream", (), {"isatty": lambda self: tty})()
    assert bars_redraw(stream) is want
