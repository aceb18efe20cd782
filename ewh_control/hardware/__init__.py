"""The real heater: MQTT bridge and its fail-safe, P1 meter reader, the agent's state file."""
