"""User-facing errors. The CLI prints their message in one line and exits with status 2."""

from __future__ import annotations


class RiskdrError(Exception):
    """Base class of every error whose message is meant for the user (no traceback)."""


class PluginNotFoundError(RiskdrError, KeyError):
    """A plugin name that no installed distribution registers."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class PluginLoadError(RiskdrError):
    """A plugin that fails to import, breaks its protocol, or is registered twice."""


class PluginRunError(RiskdrError):
    """A plugin whose own code failed while a run called it (names the plugin and its line)."""


class ConfigError(RiskdrError, ValueError):
    """Invalid configuration: names the field, the value and what is allowed."""


class OutputError(RiskdrError, OSError):
    """An output file or folder that cannot be written: names the path and the reason."""
