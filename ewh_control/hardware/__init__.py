"""The real heater: MQTT bridge and its fail-safe, Home Assistant discovery, P1 meter reader, and a
virtual (simulated) Shelly to try it all without hardware."""
