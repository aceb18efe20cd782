"""The launcher: one loop (`single`, the `simulate` executable and `python -m ewh_control.launch`),
several loops (`loops`), a replay of a recording (`replay`); the ROS run they share (`run`,
starting and stopping the node processes in `nodes`), the collector of every record
(`collector`) and the ROS parameter files (`params_file`).
"""


def __getattr__(name: str):
    """`ewh_control.launch.X` was the one-loop launcher's module before the launcher became a
    room: its names still resolve, from `ewh_control.launch.single`."""
    import importlib

    single = importlib.import_module("ewh_control.launch.single")
    try:
        return getattr(single, name)
    except AttributeError:
        raise AttributeError(f"module 'ewh_control.launch' has no attribute {name!r} (the one-loop launcher "
                             "is ewh_control.launch.single)") from None
