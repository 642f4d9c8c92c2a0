"""
Recording options shared by the writer and the command line.

Standard library only: ``ipid_bag`` imports this before it installs its signal handlers, so a
Ctrl-C right after start-up still stops a recording cleanly (exit 0, a valid bag).
"""
from __future__ import annotations

#: MCAP chunk compressions, as ``--compression`` spells them.
COMPRESSIONS = ('none', 'zstd', 'lz4')
#: Smallest split size rosbag2 accepts for MCAP (``get_minimum_split_file_size``).
MIN_SPLIT_SIZE = 1024

__all__ = ['COMPRESSIONS', 'MIN_SPLIT_SIZE']
