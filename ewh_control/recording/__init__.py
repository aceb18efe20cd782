"""Recordings: the MCAP bag format and writer, reading and recovery, the recorder node, the
recorded household inputs played back, and offline analysis (the replay launcher is `launch.replay`)."""
