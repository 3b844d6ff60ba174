"""Every file a run writes and reads: the checkpoint format, atomic writes and locks, exports, merges."""
