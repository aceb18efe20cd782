# Shelly Plus 1PM (Gen2) switching the heater, with a Shelly Plus Add-on and a DS18B20 probe in
# the tank's sensor pocket at mid-height (T_b of Eq. 10). In the Shelly web UI, Settings > MQTT:
# enable MQTT, set the server, topic prefix "shellyplus1pm-ewh", enable "RPC status notifications"
# and "Generic status update over MQTT". The add-on probe is component temperature:100.
broker:
  host: 192.168.1.10          # your MQTT broker (e.g. mosquitto on the ROS machine)
  port: 1883
  client_id: ewh-bridge
  username: ewh
  password_file: ~/.config/ewh_control/mqtt_password
  # tls: {ca_certs: /etc/ssl/certs/my-ca.pem}   # and port: 8883
  reconnect_min_s: 1
  reconnect_max_s: 120
relay:
  command_topic: shellyplus1pm-ewh/command/switch:0
  payload_on: "on"
  payload_off: "off"
  qos: 1
  republish_s: 60             # re-send the state, so a rebooted relay follows within a minute
  state:
    topic: shellyplus1pm-ewh/status/switch:0
    field: output             # {"id":0, "output":true, "apower":2391.4, ...}
power:
  topic: shellyplus1pm-ewh/status/switch:0
  field: apower
  unit: W
temperatures:
  t_backup:
    topic: shellyplus1pm-ewh/status/temperature:100
    field: tC                 # {"id":100, "tC":51.3, "tF":124.3}
    unit: C
poll:                         # the Shelly reports on change only; ask for all statuses regularly
  topic: shellyplus1pm-ewh/command
  payload: status_update
  interval_s: 30
home_assistant:               # Home Assistant MQTT discovery: one device "Water heater" (optional)
  discovery_prefix: homeassistant
  device_id: ewh_heater       # unique ids ewh_heater_<entity>; states under ewh/ewh_heater/
  device_name: Water heater
