"""The ROS contract, and the node framework every node of the stack shares.

The contract (what goes over the wire; nothing outside this package spells a topic name):
`contract` (topics relative to a namespace, record fields with units, QoS; plain Python,
importable without ROS), `hardware` (the real-heater records), `definitions` (message
definitions for recordings), `convert` (records <-> Float64MultiArray, QoS profiles; rclpy),
`fastdds.xml` (the nodes' Fast DDS profile).

The node framework (how a node of this stack is built; it lives here because ewh_sim and
tariff_monitor nodes use it too, and this is the lowest layer): `rosnode` (init, endpoints from
the contract, parameters from dataclasses, `run`), `params` (parameter files and `-p` checked
against what a node declares), `lockstep` (a step's records joined by stamp, when every step is
in), `wallclock` (local periods on the wall clock), `discovery` (DDS participants on the graph).
"""
