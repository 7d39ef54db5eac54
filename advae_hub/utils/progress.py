"""Quiet by default: hide the progress bars of the libraries under ours.

LeRobot's writes and merges, ``datasets`` ("Generating train split", "Map") and ``huggingface_hub`` each
print bars of their own inside every chunk advae_hub writes or loads, which floods the terminal under our
own per-scene bars. ``quiet_libraries()`` hides them for the duration of a block and restores every setting
afterwards; ``verbose=True`` (or ``ADVAE_HUB_VERBOSE=1`` in the environment) leaves them on.

A library's own switch set in the environment wins: ``HF_DATASETS_DISABLE_PROGRESS_BARS=0`` keeps the
``datasets`` bars and ``HF_HUB_DISABLE_PROGRESS_BARS=0`` the ``huggingface_hub`` ones.

Quiet in logs: ``progress_bar()`` is the tqdm bar of advae_hub's own loops. On a terminal it redraws in place as
tqdm does; written to a file or a pipe (stderr redirected to a log, a batch job, CI) it writes one plain line
when it starts, at most one every ``LOG_INTERVAL_S`` seconds, and one when it ends, instead of a
carriage-return frame every 0.1 s. ``ADVAE_HUB_PROGRESS=tty`` redraws in place anyway, ``ADVAE_HUB_PROGRESS=log``
writes log lines on a terminal too; ``TQDM_MININTERVAL`` / ``TQDM_MAXINTERVAL`` set the log interval.
"""

from __future__ import annotations

import importlib
import os
import sys
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from types import SimpleNamespace

VERBOSE_ENV = "ADVAE_HUB_VERBOSE"
PROGRESS_ENV = "ADVAE_HUB_PROGRESS"
LOG_INTERVAL_S = 30.0  # seconds between two lines of a bar that is not on a terminal
_CURSOR_UP = "\x1b[A"  # what tqdm writes to move between the rows of stacked bars
# LeRobot modules that call tqdm directly (``import tqdm`` / ``from tqdm import tqdm``), patched while quiet.
LEROBOT_TQDM_MODULES = ("lerobot.datasets.aggregate", "lerobot.datasets.dataset_tools")


def verbose_from_env() -> bool:
    """True when ``ADVAE_HUB_VERBOSE`` is set to 1 / true / yes / on."""
    return os.environ.get(VERBOSE_ENV, "").strip().lower() in ("1", "true", "yes", "on")


def resolve_verbose(verbose: bool | None) -> bool:
    """An explicit ``verbose`` wins; None means the environment's ``ADVAE_HUB_VERBOSE``."""
    return verbose_from_env() if verbose is None else bool(verbose)


def patch_attribute(stack: ExitStack, obj, attr: str, value) -> None:
    """Set ``obj.attr`` to ``value`` until ``stack`` closes, then put the old value back."""
    old = getattr(obj, attr)
    setattr(obj, attr, value)
    stack.callback(setattr, obj, attr, old)


def _quiet_datasets(stack: ExitStack) -> None:
    # LeRobot wraps its reads in a context that calls `datasets`' enable_progress_bar() on exit whatever the
    # state before, so a plain disable_progress_bars() does not last: make the check itself say "disabled".
    try:
        bars = importlib.import_module("datasets.utils.tqdm")
        config = importlib.import_module("datasets.config")
    except ImportError:
        return
    if getattr(config, "HF_DATASETS_DISABLE_PROGRESS_BARS", None) is False:
        return
    patch_attribute(stack, bars, "are_progress_bars_disabled", lambda: True)


def _quiet_hub(stack: ExitStack) -> None:
    try:
        hub = importlib.import_module("huggingface_hub.utils.tqdm")
        constants = importlib.import_module("huggingface_hub.constants")
    except ImportError:
        return
    if getattr(constants, "HF_HUB_DISABLE_PROGRESS_BARS", None) is not None:
        return  # the user chose in the environment
    saved = dict(hub.progress_bar_states)
    hub.progress_bar_states.clear()
    hub.progress_bar_states["_global"] = False

    def restore() -> None:
        hub.progress_bar_states.clear()
        hub.progress_bar_states.update(saved)

    stack.callback(restore)


def _quiet_lerobot(stack: ExitStack) -> None:
    import tqdm as tqdm_module

    class QuietTqdm(tqdm_module.tqdm):
        def __init__(self, *args, **kwargs):
            kwargs["disable"] = True
            super().__init__(*args, **kwargs)

    quiet_module = SimpleNamespace(**{**vars(tqdm_module), "tqdm": QuietTqdm})
    for name in LEROBOT_TQDM_MODULES:
        module = sys.modules.get(name)  # only what is imported: importing LeRobot here would cost seconds
        if module is None:
            continue
        current = getattr(module, "tqdm", None)
        if current is tqdm_module:
            patch_attribute(stack, module, "tqdm", quiet_module)
        elif isinstance(current, type) and issubclass(current, tqdm_module.tqdm):
            patch_attribute(stack, module, "tqdm", QuietTqdm)


@contextmanager
def quiet_libraries(verbose: bool | None = None) -> Iterator[bool]:
    """Hide LeRobot's, ``datasets``' and ``huggingface_hub``'s progress bars inside the block (ours stay).

    ``verbose=True`` leaves them on; None follows ``ADVAE_HUB_VERBOSE``. Yields the verbosity in effect.
    Import the LeRobot modules a block uses before entering it (their tqdm is patched only if imported).
    """
    if resolve_verbose(verbose):
        yield True
        return
    with ExitStack() as stack:
        _quiet_datasets(stack)
        _quiet_hub(stack)
        _quiet_lerobot(stack)
        yield False


def bars_redraw(stream=None) -> bool:
    """True when progress bars on ``stream`` (default: stderr) redraw in place: it is a terminal, or
    ``ADVAE_HUB_PROGRESS=tty``; False off a terminal or with ``ADVAE_HUB_PROGRESS=log``."""
    mode = os.environ.get(PROGRESS_ENV, "").strip().lower()
    if mode in ("tty", "terminal"):
        return True
    if mode == "log":
        return False
    stream = sys.stderr if stream is None else stream
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return False


class LogLines:
    """The stream of a bar that is not on a terminal: each frame tqdm draws becomes one line of its own, and
    what only moves the cursor (the carriage returns, the newlines and cursor-up codes of stacked bars, the
    blanking of a cleared bar) is dropped."""

    def __init__(self, stream):
        self._stream = stream

    def write(self, text) -> int:
        text = str(text)
        line = text.replace(_CURSOR_UP, "").strip(" \r\n")
        if not line:
            return len(text)
        self._stream.write(line + "\n")
        return len(text)

    def flush(self) -> None:
        getattr(self._stream, "flush", lambda: None)()

    def __getattr__(self, name):  # encoding, fileno...: the stream's
        if name == "_stream":
            raise AttributeError(name)
        return getattr(self._stream, name)


def progress_bar(iterable=None, **kwargs):
    """A ``tqdm.auto.tqdm(iterable, **kwargs)`` that stays quiet in logs: off a terminal (``bars_redraw``) it
    writes plain lines at most every ``LOG_INTERVAL_S`` seconds (``TQDM_MININTERVAL`` / ``TQDM_MAXINTERVAL``
    in the environment win), and a final line even for a ``leave=False`` bar."""
    from tqdm.auto import tqdm

    stream = kwargs.get("file")
    widget = any(c.__module__ == "tqdm.notebook" for c in tqdm.__mro__)  # in Jupyter: a widget, no text frames
    if not widget and not bars_redraw(stream):
        kwargs["file"] = LogLines(sys.stderr if stream is None else stream)
        kwargs["leave"] = True  # a log keeps how each stage ended
        kwargs.setdefault("ascii", True)  # log viewers and CI pages mangle the Unicode blocks
        for name in ("mininterval", "maxinterval"):  # maxinterval: tqdm's monitor thread forces a redraw after it
            if f"TQDM_{name.upper()}" not in os.environ:
                kwargs.setdefault(name, LOG_INTERVAL_S)
    return tqdm(iterable, **kwargs)
