"""The error types of the bag subsystem (:class:`UsageError` is a :class:`BagError`)."""
from __future__ import annotations


class BagError(Exception):
    """
    A bag is missing, unreadable, of a foreign layout, or a bag operation got a bad value.

    The message is one line that names the offending path, topic or value, so the command
    line tool can print it as is.
    """


class UsageError(BagError):
    """A bad command-line value or a contradiction between options (``ipid_bag`` exits 2)."""
