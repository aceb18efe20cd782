"""What every node of the stack shares: contract endpoints, parameters from dataclasses, main().

Nodes stay thin: they declare their parameters from the core's own dataclasses (so the defaults
and validation live once, in the core), create their endpoints from the contract, and hand
each message to one core call.

`run` is every node executable's main loop: `--help` lists the node's parameters (name, type,
value, description) and exits; a `-p` or parameter file value the node does not declare, a
missing or malformed parameter file, or a bad value stops it with one line (exit 2); otherwise
the node logs one start-up line with its effective parameters, and SIGINT/SIGTERM stop it
cleanly (a flag the loop checks, never a KeyboardInterrupt raised inside rclpy's C++ code, which
aborts the process).
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import io
import math
import os
import re
import signal
import sys
import textwrap
import threading
import time
import tokenize
from collections.abc import Callable
from contextlib import contextmanager

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.exceptions import InvalidParameterValueException
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64MultiArray

from msg_schemas.contract import CLOCK, CLOCK_REMAP, QosSpec, Record
from msg_schemas.convert import SchemaError, clock_from_cdr, from_cdr, qos_profile
from msg_schemas.params import ParamsFileError, ros_arguments, sections, undeclared

HELP_FLAGS = ("-h", "--help")
RCLError = _rclpy.RCLError  # what rcl raises for a command line or parameter file it refuses
# Set by the launcher for the nodes it starts: a node whose launcher is gone (killed, its terminal
# closed) stops by itself instead of waiting for a loop that will never run again.
LAUNCHER_PID_ENV = "EWH_LAUNCHER_PID"
CHECK_S = 0.2  # wall seconds between a spinning node's looks at rclpy.ok() and its launcher
# A node that stops waits up to ACKED_S for its subscribers to acknowledge what it published: a
# message still on its way when the process exits is lost. A recorder (node RECORDER_NODE) that
# is behind, as after a pause on a loaded machine, is waited for RECORDER_ACKED_S more: what it
# has not taken would be missing from the run's record, where a live view or an agent lose
# nothing that lasts. (A subscriber that died is waited for until DDS drops it, at most those.)
ACKED_S = 5.0
RECORDER_NODE = "recorder"
RECORDER_ACKED_S = 60.0
_ROS_OWN = {"start_type_description_service"}  # rclpy's, not the node's: left out of listings
_listing = False  # true while `--help` constructs a node only to list its parameters


class _ParametersListed(Exception):
    """Raised by `parameters_declared` under --help: the node stops before acting on them."""

    def __init__(self, node: Node):
        super().__init__(node.get_name())
        self.node = node


FASTDDS_PROFILES = os.path.join(os.path.dirname(os.path.abspath(__file__)), "fastdds.xml")
"""The stack's Fast DDS defaults (see the file); FASTRTPS_DEFAULT_PROFILES_FILE set by the user wins."""


def init(args: list[str] | None = None, **kwargs) -> None:
    """rclpy.init with the stack's global rules: rclpy's time source follows the clock of the
    node's namespace (contract.CLOCK_REMAP), so `use_sim_time` works in a namespaced loop; Fast
    DDS takes FASTDDS_PROFILES (fewer wake-ups per sample) unless the user names a profile file."""
    os.environ.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", FASTDDS_PROFILES)
    argv = list(sys.argv if args is None else args) or ["ewh_control"]
    rclpy.init(args=[*argv, *CLOCK_REMAP], **kwargs)


def resolved(node: Node, topic: str) -> str:
    """The full name `topic` has for `node` (its namespace and remapping rules applied): what
    graph queries need (they do not remap) and what a recording stores."""
    return node.resolve_topic_name(topic)


def record_publisher(node: Node, record: Record):
    return node.create_publisher(Float64MultiArray, record.topic, qos_profile(record.qos))


def record_subscription(node: Node, record: Record, callback: Callable[[dict], None]):
    """Subscribe to a record; `callback` gets its values, a foreign message is logged and dropped.

    The message is taken serialized and read by from_cdr: rclpy's Python message object (three
    nested messages and an array, built for every delivery) cost more than the callback's work.
    """

    def receive(data: bytes) -> None:
        try:
            values = from_cdr(record, data)
        except SchemaError as err:
            node.get_logger().error(str(err))
            return
        callback(values)

    return node.create_subscription(Float64MultiArray, record.topic, receive, qos_profile(record.qos),
                                    raw=True)


OBSERVER_POLL_S = 0.02  # wall seconds between an observer's takes of what arrived (PolledRecords)


class PolledRecords:
    """Subscriptions read in batches, or when the node needs them, not as messages arrive.

    A callback per delivery wakes the node's thread for every message (a context switch each,
    most of a delivery's cost here); these subscriptions live on a hidden node that no executor
    spins, and the node takes what has arrived with `drain()`: a timer of `node` every
    `period_s` (observers off the loop's critical path: collector, tariff monitor, recorder), and
    for a record the node needs before it can act, just before acting (e.g. the plant's household
    inputs, which arrive before the command that completes a step). Nothing is lost meanwhile:
    the contract's QoS is reliable and deep. `add(record, callback)` subscribes to a record;
    `callback(values, received_ns)` gets each in arrival order per topic, with the time DDS
    received it (epoch ns), and a foreign message is logged and dropped, as record_subscription
    does. `add_raw` hands over the serialized bytes instead (the recorder). With `period_s` None
    there is no timer: the node drains on its own ticks.
    """

    def __init__(self, node: Node, period_s: float | None = OBSERVER_POLL_S):
        self.node = node
        self.reader = Node(f"_{node.get_name()}_records", namespace=node.get_namespace(),
                           context=node.context)
        self.subs: list[tuple[type, object, Callable[[bytes, int], None]]] = []
        self.timer = None if period_s is None else node.create_timer(
            period_s, self.drain, clock=RosClock(clock_type=ClockType.STEADY_TIME))

    def add_raw(self, topic: str, msg_class: type, qos: QosSpec,
                callback: Callable[[bytes, int], None]) -> None:
        sub = self.reader.create_subscription(msg_class, topic, lambda data: None, qos_profile(qos),
                                              raw=True)
        self.subs.append((msg_class, sub, callback))

    def add(self, record: Record, callback: Callable[[dict, int], None]) -> None:
        def decoded(data: bytes, received_ns: int) -> None:
            try:
                values = from_cdr(record, data)
            except SchemaError as err:
                self.node.get_logger().error(str(err))
                return
            callback(values, received_ns)

        self.add_raw(record.topic, Float64MultiArray, record.qos, decoded)

    def drain(self) -> None:
        for msg_class, sub, callback in self.subs:
            with sub.handle:
                while (taken := sub.handle.take_message(msg_class, True)) is not None:
                    callback(taken[0], taken[1]["received_timestamp"])

    def destroy(self) -> None:
        if self.timer is not None:
            self.node.destroy_timer(self.timer)
        self.reader.destroy_node()


def clock_publisher(node: Node):
    return node.create_publisher(Clock, CLOCK.topic, qos_profile(CLOCK.qos))


def clock_subscription(node: Node, callback: Callable[[float], None]):
    """Subscribe to /clock; `callback` gets each tick's simulated time (s). The tick is taken
    serialized and read by clock_from_cdr (no Python message per tick)."""
    return node.create_subscription(Clock, CLOCK.topic, lambda data: callback(clock_from_cdr(data)),
                                    qos_profile(CLOCK.qos), raw=True)


INT_MAX = 2**63 - 1  # int64: an integer range without an upper end


def declare(node: Node, name: str, default, description: str = "", at_least=None, at_most=None):
    """Declare one parameter and return its value, converted to the type of `default`.

    Dynamic typing lets a user write `-p volume_l:=200` for a float parameter. `description`
    is what `--help` (and any ROS parameter tool) shows for it. Every parameter is read-only:
    nodes build their core objects from them once, so `ros2 param set` on a running node is
    refused with that reason instead of being accepted and silently ignored. `at_least` and
    `at_most` (inclusive) go into the descriptor's integer or floating-point range, which ROS
    tools show and rclpy enforces; a value outside is a ValueError naming the parameter.
    """
    descriptor = ParameterDescriptor(dynamic_typing=True, read_only=True,
                                     description=f"{description} (read-only: set at start-up)".lstrip())
    if at_least is not None or at_most is not None:
        if isinstance(default, int) and not isinstance(default, bool):
            descriptor.integer_range = [IntegerRange(
                from_value=-INT_MAX if at_least is None else at_least,
                to_value=INT_MAX if at_most is None else at_most, step=0)]
        else:
            descriptor.floating_point_range = [FloatingPointRange(
                from_value=-math.inf if at_least is None else float(at_least),
                to_value=math.inf if at_most is None else float(at_most), step=0.0)]
    try:
        value = node.declare_parameter(name, default, descriptor).value
    except InvalidParameterValueException:   # outside the range: the value came from an override
        given = getattr(node, "_parameter_overrides", {}).get(name)
        span = f"{'' if at_least is None else at_least}..{'' if at_most is None else at_most}"
        raise ValueError(f"parameter {name} must be within {span}"
                         + (f", got {given.value!r}" if given is not None else "")) from None
    kind = type(default)
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
        raise ValueError(f"parameter {name} must be of type {kind.__name__}, got {value!r}")
    return value


def dataclass_from_params(node: Node, cls, prefix: str = "", **fixed):
    """Build the core dataclass `cls` from ROS parameters named `prefix + field`, defaults from cls.

    Validation is the dataclass's own; its ValueError names the parameter. Each parameter's
    description is the field's comment in the dataclass source (see `field_descriptions`).
    """
    values = dict(fixed)
    descriptions = field_descriptions(cls)
    for f in dataclasses.fields(cls):
        if f.name in fixed or f.default is dataclasses.MISSING:
            continue
        values[f.name] = declare(node, prefix + f.name, f.default, descriptions[f.name])
    return cls(**values)


def field_descriptions(cls) -> dict[str, str]:
    """Each dataclass field's description: its comment (on its line or the lines above), else
    the first docstring sentence naming it in backticks, else where the class is defined."""
    where = f"see {cls.__module__}.{cls.__qualname__}"
    out = {f.name: where for f in dataclasses.fields(cls)}
    try:
        source = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):
        return out
    comments: dict[int, str] = {}
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            comments[tok.start[0]] = tok.string.lstrip("#").strip()
    lines = source.splitlines()
    doc = " ".join((cls.__doc__ or "").split())
    sentences = re.split(r"(?<=[.;])\s+(?=[A-Z])", doc)
    for item in ast.parse(source).body[0].body:
        if not (isinstance(item, ast.AnnAssign) and isinstance(item.target, ast.Name)):
            continue
        name, line = item.target.id, item.lineno
        if name not in out:
            continue
        above = []
        k = line - 1
        while k >= 1 and lines[k - 1].strip().startswith("#"):
            above.insert(0, comments.get(k, ""))
            k -= 1
        text = comments.get(line) or " ".join(above)
        if not text:
            text = next((s for s in sentences if f"`{name}`" in s), "")
        if text:
            out[name] = text
    return out


def parameters_declared(node: Node) -> None:
    """Mark the end of a node's parameter declarations, before it opens files or devices.

    Under --help the node stops here (its parameters are listed instead); otherwise a no-op.
    A node whose constructor has no side effects beyond creating endpoints needs no mark.
    """
    if _listing:
        raise _ParametersListed(node)


def wants_help(args: list[str] | None) -> bool:
    """`-h`/`--help` anywhere among the arguments (before or after `--ros-args`)."""
    return any(a in HELP_FLAGS for a in (sys.argv[1:] if args is None else args))


def parameter_lines(node: Node) -> list[str]:
    """One line per declared parameter: name, type, effective value and description."""
    names = sorted(set(node.list_parameters([], 0).names) - _ROS_OWN)
    out = []
    for name, param, descriptor in zip(names, node.get_parameters(names), node.describe_parameters(names)):
        value = param.value
        kind = type(value).__name__ if value is not None else "unset"
        sim_time = "use the namespace's clock (simulated time)" if name == "use_sim_time" else ""
        text = descriptor.description or sim_time
        for span in (*descriptor.integer_range, *descriptor.floating_point_range):
            ends = [v if abs(v) not in (INT_MAX, math.inf) else "" for v in (span.from_value, span.to_value)]
            text += f" [range {ends[0]}..{ends[1]}]"
        out.append(f"  {name} ({kind}, {value!r}){': ' + text if text else ''}")
    return out


def startup_line(node: Node) -> str:
    """The node's effective parameters in one line, logged once at start-up."""
    names = sorted(set(node.list_parameters([], 0).names) - _ROS_OWN)
    values = ", ".join(f"{n}={p.value!r}" for n, p in zip(names, node.get_parameters(names)))
    return f"started with {values}"


def _listed(node_factory: Callable[[], Node]) -> tuple[Node, Callable[[], None]]:
    """The node as --help builds it (stopped at `parameters_declared`) and how to destroy it;
    a bad parameter raises the node's own ValueError (or OSError)."""
    global _listing
    _listing = True
    try:
        node = node_factory()
        return node, node.destroy_node
    except _ParametersListed as listed:  # half built: only the base class knows how to go
        node = listed.node
        return node, lambda: Node.destroy_node(node)
    finally:
        _listing = False


def declared_parameters(node_class, values: dict, namespace: str = "/") -> set[str]:
    """The parameters `node_class` declares when given `values` (which may decide what else it
    declares, e.g. a controller's), built unseen (no discovery) in a context of its own and not
    run; ValueError naming a value the node refuses (a wrong type, out of range)."""
    from rclpy.parameter import Parameter

    overrides = []
    for name, value in values.items():
        try:
            overrides.append(Parameter(name, value=value))
        except (TypeError, ValueError):
            raise ValueError(f"parameter {name}: {value!r} is no ROS parameter value") from None
    context = rclpy.Context()
    saved = os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE")
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "OFF"   # rcl reads it at init
    try:
        rclpy.init(args=["declared_parameters"], context=context)
    finally:
        if saved is None:
            os.environ.pop("ROS_AUTOMATIC_DISCOVERY_RANGE")
        else:
            os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = saved
    try:
        node, destroy = _listed(lambda: node_class(context=context, parameter_overrides=overrides,
                                                   namespace=namespace))
        names = set(node.list_parameters([], 0).names)
        destroy()
        return names
    finally:
        rclpy.try_shutdown(context=context)


def _rcl_message(err: Exception) -> str:
    """rcl's error as one line, without its source location."""
    text = " ".join(str(err).split())
    return re.sub(r"(\. Error: error not set)?,? at /\S+:\d+", "", text)


def init_or_exit(args: list[str] | None, **kwargs) -> None:
    """`init`, or exit 2 with one line for a parameter file that is missing or malformed (named
    by its path) or a command line rcl refuses, never rcl's traceback."""
    argv = list(sys.argv if args is None else args)
    try:
        for path in ros_arguments(argv)[0]:
            sections(path)
        init(argv, **kwargs)
    except ParamsFileError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    except RCLError as err:
        print(f"error: ROS refuses the command line: {_rcl_message(err)}", file=sys.stderr)
        sys.exit(2)


def print_help(node_factory: Callable[[], Node], args: list[str] | None) -> int:
    """List the node's parameters (with any `-p` overrides applied) without running it; status."""
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "OFF"  # build the node unseen by any other
    argv = [a for a in (sys.argv if args is None else args) if a not in HELP_FLAGS]
    init_or_exit(argv, signal_handler_options=SignalHandlerOptions.NO)
    module = sys.modules.get(getattr(node_factory, "__module__", ""), None)
    exe = os.path.basename(sys.argv[0]) or "node"
    summary = ((module.__doc__ or "").strip().splitlines() or [""])[0] if module else ""
    node, problem, destroy = None, None, None
    try:
        node, destroy = _listed(node_factory)
    except (ValueError, OSError) as err:
        problem = str(err)
    print(f"usage: {exe} [-h] [--ros-args [--log-level LEVEL] [-p NAME:=VALUE ...]]")
    if summary:
        print(f"\n{summary}")
    if node is None:
        print(f"\nerror: with these parameters the node does not start: {problem}")
        rclpy.try_shutdown()
        return 2
    print("\nparameters (name (type, value), description); set with -p NAME:=VALUE:")
    print("\n".join(parameter_lines(node)))
    switches = [n for n in ("controller", "clock_mode") if node.has_parameter(n)]
    if switches:
        print(f"\nOther values of {' and '.join(switches)} declare other parameters; list them "
              f"with e.g.\n  {exe} --help --ros-args -p {switches[-1]}:=VALUE")
    destroy()
    rclpy.try_shutdown()
    return 0


@contextmanager
def stop_on_signals():
    """An event that SIGINT and SIGTERM set instead of raising, so a stop never lands inside C++
    code; the previous handlers come back on exit."""
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda signum, frame: stop.set())
                for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def run(node_factory: Callable[[], Node], args=None,
        done: Callable[[Node], bool] = lambda node: False) -> Node:
    """Spin one node until SIGINT/SIGTERM (or until `done(node)`), then return it (destroyed), so
    main() can turn its end state into an exit status; a bad parameter or an unusable file exits
    with status 2 and its message; `--help` lists the parameters."""
    if wants_help(args):
        sys.exit(print_help(node_factory, args))
    with stop_on_signals() as stop:
        init_or_exit(args, signal_handler_options=SignalHandlerOptions.NO)
        try:
            node = node_factory()
            problems = undeclared(node.get_fully_qualified_name(), node.list_parameters([], 0).names,
                                  list(sys.argv if args is None else args))
            if problems:   # rcl would ignore them: a misspelt name would leave its default unseen
                node.destroy_node()
                raise ValueError("; ".join(problems))
        except (ValueError, OSError) as err:
            print(f"error: {err}", file=sys.stderr)
            rclpy.try_shutdown()
            sys.exit(2)
        node.get_logger().info(startup_line(node))
        launcher = int(os.environ.get(LAUNCHER_PID_ENV, "0"))
        executor = EventsExecutor()
        executor.add_node(node)
        try:
            # EventsExecutor.spin() neither yields to signals nor sleeps; spin_once does both.
            # (Its spin_until_future_complete with a timeout does not return either while events
            # keep coming, as they do all through a run.)
            # rclpy.ok() and the launcher are looked at every CHECK_S, not after every event: a
            # step is several events, and those looks (a syscall each) cost as much as a callback.
            next_check = 0.0
            while not stop.is_set() and not done(node):
                executor.spin_once(timeout_sec=CHECK_S)
                now = time.monotonic()
                if now < next_check:
                    continue
                next_check = now + CHECK_S
                if not rclpy.ok():
                    break
                if launcher and os.getppid() != launcher:
                    node.get_logger().warning(f"the launcher (pid {launcher}) is gone; stopping")
                    break
        except ExternalShutdownException:
            pass
        finally:
            executor.shutdown()
            wait_for_acks(node)
            node.destroy_node()
            rclpy.try_shutdown()
    return node


def wait_for_acks(node: Node, timeout_s: float = ACKED_S, recorder_s: float = RECORDER_ACKED_S) -> bool:
    """Wait (at most `timeout_s` in all) until every subscriber has acknowledged every message
    `node`'s reliable publishers sent, so none is lost when the node goes; `recorder_s` more for
    the topics a recorder subscribes to; say what is still not acknowledged."""
    from rclpy.duration import Duration

    def unacked(publishers, wait_s: float) -> list:
        deadline = time.monotonic() + wait_s
        return [pub for pub in publishers if rclpy.ok(context=node.context) and not
                pub.wait_for_all_acked(Duration(seconds=max(0.0, deadline - time.monotonic())))]

    late = unacked(node.publishers, timeout_s)
    recorded = [pub for pub in late if any(info.node_name == RECORDER_NODE
                                           for info in node.get_subscriptions_info_by_topic(pub.topic_name))]
    if recorded:
        node.get_logger().info(f"waiting up to {recorder_s:g} s for the recorder to take what it has not yet "
                               f"on {', '.join(pub.topic_name for pub in recorded)}")
        late = [pub for pub in late if pub not in recorded] + unacked(recorded, recorder_s)
    if late:
        node.get_logger().warning(f"stopping with messages on {', '.join(pub.topic_name for pub in late)} "
                                  "that a subscriber has not acknowledged (behind, or gone)")
    return not late
