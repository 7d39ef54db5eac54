"""User errors: mistakes in the input (a name, a config value, a file on disk, the machine's set-up) that the
user can fix. ``advae-hub`` prints them as one line and exits with status 2; any other exception is a bug and
keeps its traceback. Each class also derives from the built-in type such a mistake raised before, so
``except ValueError`` / ``except KeyError`` keep catching them.

This module imports nothing from advae_hub: every layer may raise these.
"""

from __future__ import annotations


class AdvaeHubError(Exception):
    """Base class of the errors that report bad user input rather than a bug."""


class ConfigError(AdvaeHubError, ValueError):
    """A config value or command-line argument is invalid."""


class UnknownNameError(AdvaeHubError, KeyError):
    """A dataset, model, recipe, episode set or other registered name does not exist."""

    def __str__(self) -> str:  # KeyError would repr() the message, quotes and all
        return str(self.args[0]) if self.args else ""


class DiskFullError(AdvaeHubError, OSError):
    """A filesystem ran out of space or quota while writing; the message names where, and how much more is needed."""
