"""The ROS contract: every topic's name, message type, fields with units, QoS, and conversions.

Nothing outside this package spells a topic name. `contract` is plain Python (importable without
ROS); `convert` and `rosnode` hold the rclpy side.
"""
