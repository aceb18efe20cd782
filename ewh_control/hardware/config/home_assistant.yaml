# A generic Home Assistant-style MQTT switch and sensors (any relay and probe that HA's MQTT
# integration drives: ESPHome, Tasmota with custom topics, Zigbee2MQTT via templates, ...).
# Plain payloads: "ON"/"OFF" for the switch, numbers for the sensors.
broker:
  host: homeassistant.local
  port: 8883
  client_id: ewh-bridge
  username: ewh
  password_file: ~/.config/ewh_control/mqtt_password
  tls:
    ca_certs: /etc/ssl/certs/ca-certificates.crt
  reconnect_min_s: 1
  reconnect_max_s: 120
relay:
  command_topic: home/boiler/relay/set
  payload_on: "ON"
  payload_off: "OFF"
  qos: 1
  retain: false
  state:
    topic: home/boiler/relay/state
power:
  topic: home/boiler/power
  unit: kW
temperatures:
  t_backup:
    topic: home/boiler/temperature/middle
    unit: C
  t_top:
    topic: home/boiler/temperature/top
    unit: C
home_assistant:               # Home Assistant MQTT discovery: one device "Water heater" (optional)
  discovery_prefix: homeassistant
  device_id: ewh_heater       # unique ids ewh_heater_<entity>; states under ewh/ewh_heater/
  device_name: Water heater
