"""The agent: its decision core (`core`), the controllers by name (`registry`), the state file
that carries it across restarts (`state_store`) and its ROS node (`node`).

The decision rule itself (Observation, the backup H of Eq. 10) is `ewh_control.control`'s: the
learners and planners build on it too, and sit below this room, which names them.
"""
