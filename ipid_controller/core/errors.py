"""Error types of the core, one per subsystem, each refining the builtin it specialises."""
from __future__ import annotations


class ConfigError(ValueError):
    """
    A parameter, scenario or reference dict has a bad or missing value.

    The message always names the offending key and, where it helps, the allowed values.
    """
