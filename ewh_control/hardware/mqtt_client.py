"""The paho-mqtt client of both ends of the heater's MQTT link, the bridge and the virtual heater,
set up from a bridge YAML's broker section (no ROS here).

The callbacks are paho-mqtt 2.x's (`CallbackAPIVersion.VERSION2`); paho-mqtt 1.x (Debian 12's
apt package python3-paho-mqtt is 1.6) has no such API, so `paho_problem` names what to install
before anything starts.
"""

from __future__ import annotations

import ssl

from ewh_control.hardware.bridge_config import Broker

PAHO_FIX = "pip install 'paho-mqtt>=2,<3' (the pinned one: requirements.txt)"


def paho_problem() -> str | None:
    """One line saying why the installed paho-mqtt cannot serve, or None when it can."""
    try:
        import paho.mqtt
        import paho.mqtt.client as mqtt
    except ImportError:
        return f"paho-mqtt is not installed: {PAHO_FIX}"
    if hasattr(mqtt, "CallbackAPIVersion"):
        return None
    version = getattr(paho.mqtt, "__version__", "of unknown version")
    return (f"paho-mqtt {version} is installed, but the MQTT link needs paho-mqtt >= 2.0 (its "
            f"CallbackAPIVersion.VERSION2 callbacks; Debian 12's python3-paho-mqtt is 1.6): {PAHO_FIX}")


def mqtt_client(broker: Broker, client_id: str, on_event):
    """A paho client for `broker` (credentials, TLS, reconnect back-off), not yet connected;
    `on_event(kind, *args)` gets ("connect", reason), ("disconnect", reason) and
    ("message", topic, payload) from paho's network thread."""
    import paho.mqtt.client as mqtt

    client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=client_id)
    if broker.username is not None:
        client.username_pw_set(broker.username, broker.password)
    if broker.tls is not None:
        client.tls_set(ca_certs=broker.tls.ca_certs, certfile=broker.tls.certfile, keyfile=broker.tls.keyfile,
                       cert_reqs=ssl.CERT_REQUIRED)
        client.tls_insecure_set(broker.tls.insecure)
    client.reconnect_delay_set(broker.reconnect_min_s, broker.reconnect_max_s)
    client.on_connect = lambda c, userdata, flags, reason, props: on_event("connect", reason)
    client.on_disconnect = lambda c, userdata, flags, reason, props: on_event("disconnect", reason)
    client.on_message = lambda c, userdata, msg: on_event("message", msg.topic, msg.payload)
    return client
