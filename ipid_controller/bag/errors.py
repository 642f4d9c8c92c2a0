"""The one error type of the bag subsystem."""
from __future__ import annotations


class BagError(Exception):
    """
    A bag is missing, unreadable, of a foreign layout, or a bag operation got a bad value.

    The message is one line that names the offending path, topic or value, so the command
    line tool can print it as is.
    """
