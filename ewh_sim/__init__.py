"""Simulation components of ewh_control that do not depend on ROS."""
