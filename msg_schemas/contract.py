"""Topics of the closed loop, as plain data.

Only std_msgs and rosgraph_msgs types are used (no custom IDL). A lockstep record is a
std_msgs/Float64MultiArray whose single layout dimension is labelled with the comma-separated
field names (units in the names), so a log is self-describing and a receiver can refuse a record
of another schema. The first field of every record is `stamp_s`: the UTC epoch seconds of the start
of the 15-min step the record belongs to; nodes join records of one step by this stamp.

Topic names are relative (`ewh/power`), so a node's namespace (`--ros-args -r __ns:=/heater2`)
puts a whole loop under it and several heaters share one ROS graph; `resolve` gives the full name.
The clock is relative too (`clock`: /clock in the root namespace, as ROS's sim time expects, and
/heater2/clock in /heater2): each namespaced loop has its own simulated time. rclpy's own time
source (`use_sim_time`) subscribes to the absolute /clock; `rosnode.init` remaps it to `clock`
for every node of the stack (CLOCK_REMAP), so its ROS time is its own loop's.

Step semantics, written once: for step k starting at stamp t_k,
- /ewh/state carries the tank temperatures at t_k (before the step),
- /household/inputs carries mean PV and load power over [t_k, t_k + 900 s) and litres drawn then,
- /ewh/command carries the element command applied over [t_k, t_k + 900 s),
- /ewh/power carries the mean element power over [t_k, t_k + 900 s) (what the meter sees),
- /tariff/summary carries the tariff after metering step k.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum


@dataclass(frozen=True)
class QosSpec:
    """QoS as plain data; `convert.qos_profile` turns it into an rclpy QoSProfile."""

    reliable: bool = True
    transient_local: bool = False
    depth: int = 1000


# Lockstep records: reliable, transient-local so a node that joins late still gets the first
# steps (receivers drop records whose stamp they have already handled), and deep enough on both
# sides for a simulated year: observers (tariff monitor, collector) may fall behind the loop on a
# busy machine, and a KEEP_LAST writer or reader silently drops what overflows its depth.
LOCKSTEP_QOS = QosSpec(reliable=True, transient_local=True, depth=100_000)
# /clock: one tick per step, every tick delivered (reliable, as deep and transient-local as the
# records: a slow recorder falls behind without losing ticks, a restarted playback gets the tick
# it missed). rclpy's own best-effort, volatile time-source subscription is compatible with it.
CLOCK_QOS = LOCKSTEP_QOS


class DecidedBy(IntEnum):
    """Who chose the element command the plant applied in a step (/ewh/power `decided_by`)."""

    AGENT = 0        # the agent's command, to the step as first published
    ASKED_AGAIN = 1  # the agent's command, after the plant published the step again
    BACKUP = 2       # the heater's backup H (Eq. 10): the agent was gone (or silent after retries)


@dataclass(frozen=True)
class Record:
    """A stamped vector of named float64 fields on one topic."""

    topic: str
    fields: tuple[str, ...]
    description: str
    qos: QosSpec = LOCKSTEP_QOS
    msg_type: str = "std_msgs/msg/Float64MultiArray"

    @property
    def label(self) -> str:
        return ",".join(self.fields)


@dataclass(frozen=True)
class Topic:
    """A topic carrying a standard message as it is."""

    topic: str
    msg_type: str
    description: str
    qos: QosSpec


CLOCK = Topic("clock", "rosgraph_msgs/msg/Clock",
              "Simulated time, published by the plant simulator at each step start.", CLOCK_QOS)

HOUSEHOLD = Record(
    "household/inputs",
    ("stamp_s", "pv_w", "load_w", "draw_l", "f_e", "f_p_w"),
    "Household inputs of one step: mean PV power [W], mean inflexible load [W], hot water drawn at "
    "the tap [L], and the day's PV forecast features F_E [-] (Eq. 8) and F_P [W] (Eq. 9).",
)
EWH_STATE = Record(
    "ewh/state",
    ("stamp_s", "t_top_c", "t_bottom_c", "t_backup_c", "t_mean_c"),
    "Tank temperatures [C] at the step start: layers, backup sensor T_b (mid-height, Eq. 10), mean mu^T (Eq. 7).",
)
EWH_COMMAND = Record(
    "ewh/command",
    ("stamp_s", "u", "u_policy", "fallback"),
    "Element command for the step: u applied after the backup controller (0/1), what the policy "
    "asked (0/1), and 1 when a bad reading forced the safe action.",
)
EWH_POWER = Record(
    "ewh/power",
    ("stamp_s", "p_ewh_w", "t_outlet_c", "cutout", "u_applied", "decided_by"),
    "Mean element power of the step [W], temperature of the drawn water [C] (NaN without draw), "
    "1 when the heater's own safety cut-out acted, the command the plant applied (0/1), and who "
    "chose it (DecidedBy: 0 agent, 1 agent after the step was published again, 2 backup H).",
)
TARIFF = Record(
    "tariff/summary",
    ("stamp_s", "month_peak_kw", "mmp_kw", "bill_eur", "offtake_kwh", "self_consumption_ratio"),
    "Tariff after the step: current month peak [kW] (Eq. 1 inner max), mean month peak [kW] (Eq. 1), "
    "bill to date [EUR] (Eq. 3), net offtake [kWh], EWH self-consumption ratio (Eq. 6).",
)

RECORDS = (HOUSEHOLD, EWH_STATE, EWH_COMMAND, EWH_POWER, TARIFF)

CLOCK_REMAP = ("--ros-args", "-r", "/clock:=clock")
"""Arguments that remap rclpy's time source (absolute /clock) to the node's namespace's clock.
A user's own `-r /clock:=...` given before them wins (ROS applies the first matching rule)."""


def namespace_of(text: str) -> str:
    """A namespace as ROS spells it: "/" or "/a/b" (from "a/b", "/a/b/", "" ...); ValueError
    naming a part that is not a ROS name token."""
    parts = [p for p in text.strip().split("/") if p]
    for part in parts:
        if not (part[0].isalpha() or part[0] == "_") or not all(c.isalnum() or c == "_" for c in part):
            raise ValueError(f"namespace {text!r}: {part!r} is not a ROS name (letters, digits, "
                             "underscores, not starting with a digit)")
    return "/" + "/".join(parts)


def resolve(topic: str, namespace: str = "/") -> str:
    """The full name of a relative contract topic in `namespace` (an absolute one is as it is)."""
    if topic.startswith("/"):
        return topic
    ns = namespace_of(namespace)
    return f"{ns.rstrip('/')}/{topic}"


def split_name(full: str, topics) -> tuple[str, str] | None:
    """(namespace, contract topic) of a full topic name that ends in one of `topics`, else None."""
    for topic in topics:
        if full == "/" + topic:
            return "/", topic
        if full.endswith("/" + topic) and full.startswith("/"):
            return full[:-len(topic) - 1], topic
    return None
