"""The project's own exception types (importable from anywhere: this module imports nothing)."""

from __future__ import annotations


class ConfigError(ValueError):
    """A configuration value is out of range or inconsistent; the message names it."""
