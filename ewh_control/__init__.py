"""Control side of the stack, one room (subpackage) per role; rooms import each other one way.

- control: the decision rule (Observation, the backup H of Eq. 10) and the rule controllers HC, RBC
- learning: PPO and the expert actor (paper Eq. 4, 7, 11-17), the vectorised env and the trainer
- planning: the perfect-foresight optimum and MPC (HiGHS)
- agent: the agent's core, the controller registry, its state file and its ROS node
- scoring: a run's per-step trace and its summary (bill, MMP, comfort), for every kind of run
- simulation: the closed loop in one process, without ROS
- launch: the launcher (one loop, several loops, replay), its collector and parameter files
- recording: MCAP recording, offline analysis, the recorded household inputs played back
- foxglove: the live view and the Foxglove layout
- hardware: a real heater (MQTT bridge, fail-safe, P1 meter, virtual heater)
- experiment: the paper's experiment grid and its report
`atomic` (atomic file writes) is the one module every room may use.
"""
