"""The MQTT bridge's decisions, without MQTT or ROS (the node in mqtt_bridge.py carries them out).

`BridgeCore` takes what arrives (MQTT connects, losses and messages, the agent's command, the
tariff) and a tick every `tick_s`, and answers with actions, (kind, payload) pairs:
- ("mqtt", Publish): publish on the broker; ("subscribe", topic), ("unsubscribe", topic);
- ("state" | "heater" | "fallback", values): publish that ROS record (live /ewh/state, HEATER,
  FALLBACK of msg_schemas);
- ("info" | "warning" | "error", text): log it.
The relay state is `Failsafe.step`'s, overridden by the Home Assistant pause switch; `RelayLink`
says when it goes out. Home Assistant's discovery, states and switch are `HomeAssistantLink`'s.
Times are arguments: `now_s` wall time (stamps), `mono_s` a monotonic clock (intervals).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version

from ewh_control.hardware import ha_discovery as ha
from ewh_control.hardware.bridge_config import BridgeConfig
from ewh_control.hardware.failsafe import Failsafe, Mode, Output, RelayLink

PAUSED = Output(1, Mode.APPLIANCE_THERMOSTAT, "agent paused from Home Assistant: relay on, the appliance "
                                              "thermostat rules")
# After a connect, while the pause switch's retained state may still be on its way (a restarted
# bridge), the relay keeps what it does for this long [s] instead of taking a command the pause
# would overrule the moment it arrives (seen: a paused heater switched off for one tick).
PAUSE_RESTORE_S = 1.0


@dataclass(frozen=True)
class Publish:
    topic: str
    payload: str | bytes
    qos: int = 1
    retain: bool = False


def package_version() -> str:
    """The installed ewh_control version Home Assistant shows, or "source checkout"."""
    try:
        return version("ewh_control")
    except PackageNotFoundError:
        return "source checkout"


class HomeAssistantLink:
    """Home Assistant's side of the bridge: discovery, retained entity states, the pause switch."""

    def __init__(self, config: BridgeConfig, sw_version: str):
        self.config, self.ha, self.sw_version = config, config.home_assistant, sw_version
        self.paused, self.pause_known = False, False
        self.sent: dict[str, str] = {}     # state topic -> last payload published

    def last_will(self) -> Publish:
        return Publish(ha.bridge_availability(self.ha), ha.OFFLINE, retain=True)

    def announce(self) -> list:
        """On (re)connect or Home Assistant's start: availability, discovery, subscriptions."""
        out = [("mqtt", Publish(ha.bridge_availability(self.ha), ha.ONLINE, retain=True))]
        out += [("mqtt", Publish(topic, json.dumps(payload), retain=True))
                for topic, payload in ha.discovery_messages(self.config, self.sw_version).items()]
        self.sent = {}   # publish every state again
        out += [("subscribe", ha.pause_command_topic(self.ha)), ("subscribe", ha.birth_topic(self.ha))]
        if not self.pause_known:   # the switch's retained state survives a bridge restart
            out.append(("subscribe", ha.state_topic(self.ha, "agent_paused")))
        return out

    def on_message(self, topic: str, payload: bytes) -> list | None:
        """The pause switch and Home Assistant's birth message; None for other topics."""
        if topic == ha.birth_topic(self.ha):
            return self.announce() if payload.strip() == b"online" else []
        restore = topic == ha.state_topic(self.ha, "agent_paused")
        if topic != ha.pause_command_topic(self.ha) and not restore:
            return None
        out = []
        if restore:
            out.append(("unsubscribe", topic))
            if self.pause_known:
                return out
        paused = ha.parse_switch(payload)
        if paused is None:
            return out + [("warning", f"pause switch: expected ON or OFF on {topic}, got {payload[:40]!r}")]
        self.pause_known = True
        if paused != self.paused:
            self.paused = paused
            out.append(("warning", "agent paused from Home Assistant: the heater's thermostat rules"
                        if paused else "agent resumed from Home Assistant"))
        return out

    def states(self, values: dict, agent_online: bool) -> list:
        """Each entity's state that changed (retained), and the agent's availability."""
        topics = {ha.agent_availability(self.ha): ha.ONLINE if agent_online else ha.OFFLINE}
        for entity in ha.entities(self.config):
            if entity.key in values:
                payload = ha.state_payload(entity, values[entity.key])
                if payload is not None:
                    topics[ha.state_topic(self.ha, entity.key)] = payload
        out = []
        for topic, payload in topics.items():
            if self.sent.get(topic) != payload:
                out.append(("mqtt", Publish(topic, payload, retain=True)))
                self.sent[topic] = payload
        return out


class BridgeCore:
    """What the bridge knows (latest readings, command, mode) and what it does about it."""

    def __init__(self, config: BridgeConfig, failsafe: Failsafe, sw_version: str = "source checkout"):
        self.config, self.failsafe = config, failsafe
        self.routes: dict[str, list[str]] = {}    # MQTT topic -> reading names
        for name, source in config.sources().items():
            self.routes.setdefault(source.topic, []).append(name)
        self.latest: dict[str, tuple[float, float]] = {}   # name -> (wall stamp_s, value)
        self.command: tuple[float, int, bool] | None = None   # (stamp_s, u, agent fell back)
        self.agent_command: dict | None = None
        self.tariff: dict | None = None
        self.mode: Mode | None = None
        self.link = RelayLink(config.relay.republish_s, failsafe.params.reading_timeout_s)
        self.polled_at = -math.inf
        self.connected, self.connected_mono_s = False, -math.inf
        self.home = HomeAssistantLink(config, sw_version) if config.home_assistant is not None else None

    def last_will(self) -> Publish | None:
        return self.home.last_will() if self.home else None

    def on_command(self, values: dict) -> None:
        if math.isfinite(values["u"]):
            self.command = (values["stamp_s"], int(values["u"]), values["fallback"] != 0.0)
            self.agent_command = values

    def on_tariff(self, values: dict) -> None:
        if self.tariff is None or values["stamp_s"] >= self.tariff["stamp_s"]:
            self.tariff = values

    def on_connect(self, refused: str | None, mono_s: float) -> list:
        """`refused`: the broker's reason when it refused the connection, else None."""
        if refused is not None:
            return [("error", f"MQTT broker refused the connection: {refused}")]
        self.connected, self.polled_at = True, -math.inf   # re-send the command, ask for readings now
        self.connected_mono_s = mono_s
        self.link.reconnected(mono_s)
        b = self.config.broker
        out = [("info", f"connected to MQTT broker {b.host}:{b.port}")]
        out += [("subscribe", topic) for topic in self.routes]
        return out + (self.home.announce() if self.home else [])

    def on_disconnect(self, reason: str) -> list:
        self.connected = False
        b = self.config.broker
        return [("warning", f"lost MQTT broker {b.host}:{b.port} ({reason}); the relay keeps its last state "
                            f"until reconnected (retrying every {b.reconnect_min_s:g} s doubling to "
                            f"{b.reconnect_max_s:g} s)")]

    def on_message(self, topic: str, payload: bytes, now_s: float) -> list:
        handled = self.home.on_message(topic, payload) if self.home else None
        if handled is not None:
            return handled
        sources = self.config.sources()
        names = self.routes.get(topic, ())
        for name in names:
            source = sources[name]
            value = source.switch_state(payload) if name == "relay_state" else source.value(payload)
            self.latest[name] = (now_s, value)
        out = []
        if {"t_backup", "t_top"} & set(names):
            out.append(("state", self.state_values(now_s)))
        if {"relay_state", "power"} & set(names):
            out.append(("heater", self.heater_values(now_s)))
        return out

    def tick(self, now_s: float, mono_s: float) -> list:
        """The relay decision of this tick, and what goes out because of it."""
        reading = self.latest.get("t_backup")
        out = self.failsafe.step(now_s, reading, self.command)
        paused = bool(self.home and self.home.paused)
        if paused:
            self.failsafe.u, out = PAUSED.u, PAUSED
        actions = self._mode_change(now_s, out, reading) if out.mode != self.mode else []
        if self.home and not self.home.pause_known and mono_s - self.connected_mono_s < PAUSE_RESTORE_S:
            return actions   # the pause switch's retained state may still come (PAUSE_RESTORE_S)
        if self.connected and self.link.due(out, mono_s, now_s, self.latest.get("relay_state"), ordered=paused):
            relay = self.config.relay
            actions.append(("mqtt", Publish(relay.command_topic, relay.payload_on if out.u else relay.payload_off,
                                            relay.qos, relay.retain)))
            if self.link.mark_sent(out.u, mono_s):
                actions.append(("heater", self.heater_values(now_s)))
        poll = self.config.poll
        if self.connected and poll is not None and mono_s - self.polled_at >= poll.interval_s:
            actions.append(("mqtt", Publish(poll.topic, poll.payload)))
            self.polled_at = mono_s
        if self.home and self.connected:
            actions += self._home_assistant_states(now_s, out)
        return actions

    def stopping(self) -> list[Publish]:
        """What to publish before a clean disconnect, which sends no last will."""
        return [self.home.last_will()] if self.home and self.connected else []

    def state_values(self, now_s: float) -> dict:
        t_b = self.latest.get("t_backup", (now_s, math.nan))[1]
        t_top = self.latest["t_top"][1] if "t_top" in self.latest else t_b
        return {"stamp_s": now_s, "t_top_c": t_top, "t_bottom_c": t_b, "t_backup_c": t_b,
                "t_mean_c": (t_top + t_b) / 2.0}

    def heater_values(self, now_s: float) -> dict:
        return {"stamp_s": now_s, "relay_on": self.latest.get("relay_state", (now_s, math.nan))[1],
                "p_ewh_w": self.latest.get("power", (now_s, math.nan))[1],
                "u": self.failsafe.u, "mode": float(self.mode if self.mode is not None else math.nan)}

    def _mode_change(self, now_s: float, out: Output, reading) -> list:
        previous, self.mode = self.mode, out.mode
        nan = math.nan
        log = (("info", "fail-safe mode AGENT: the agent's commands rule") if out.mode == Mode.AGENT
               else ("warning", f"fail-safe mode {out.mode.name}: {out.reason}"))
        return [log, ("fallback", {
            "stamp_s": now_s, "mode": float(out.mode),
            "previous_mode": float(previous) if previous is not None else nan,
            "t_backup_c": reading[1] if reading else nan,
            "reading_age_s": now_s - reading[0] if reading else nan,
            "command_age_s": now_s - self.command[0] if self.command else nan})]

    def _home_assistant_states(self, now_s: float, out: Output) -> list:
        agent_online = (self.command is not None
                        and now_s - self.command[0] <= self.failsafe.params.command_timeout_s)
        latest = {key: self.latest[name][1] for key, name in
                  (("t_backup", "t_backup"), ("t_top", "t_top"), ("element_power", "power"))
                  if name in self.latest}
        command = self.agent_command if agent_online else None
        tariff = self.tariff or {}
        paused = self.home.paused
        return self.home.states({
            **latest, "relay_command": out.u, "agent_command": command["u"] if command else None,
            "command_reason": ha.command_reason(paused, out.mode, out.u, command),
            "failsafe_mode": out.mode.name.lower(),
            "month_peak": tariff.get("month_peak_kw"), "mmp": tariff.get("mmp_kw"),
            "bill": tariff.get("bill_eur"), "agent_paused": paused}, agent_online)
