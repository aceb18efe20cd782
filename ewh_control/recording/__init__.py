"""Recordings: the MCAP bag format, the recorder node, replay and offline analysis."""
