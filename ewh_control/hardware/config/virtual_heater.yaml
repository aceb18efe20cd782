# Try the real-heater path without hardware: the bridge and the virtual heater
# (python -m ewh_control.hardware.virtual_heater) on a local mosquitto without a password
# (mosquitto 2 started without a config file listens on 127.0.0.1:1883 and lets anyone in).
# The device sections are those of shelly_plus_1pm.yaml: the virtual heater plays that Shelly.
broker:
  host: 127.0.0.1
  port: 1883
  client_id: ewh-bridge
  reconnect_min_s: 1
  reconnect_max_s: 30
relay:
  command_topic: shellyplus1pm-ewh/command/switch:0
  payload_on: "on"
  payload_off: "off"
  qos: 1
  republish_s: 60
  state:
    topic: shellyplus1pm-ewh/status/switch:0
    field: output
power:
  topic: shellyplus1pm-ewh/status/switch:0
  field: apower
  unit: W
temperatures:
  t_backup:
    topic: shellyplus1pm-ewh/status/temperature:100
    field: tC
    unit: C
poll:
  topic: shellyplus1pm-ewh/command
  payload: status_update
  interval_s: 30
home_assistant:
  discovery_prefix: homeassistant
  device_id: ewh_virtual_heater
  device_name: Water heater (virtual)
