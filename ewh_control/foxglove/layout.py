"""The Foxglove layout shipped as docs/foxglove/ewh_layout.json, built from the contract.

    python -m ewh_control.foxglove.layout [--out docs/foxglove/ewh_layout.json] [--check]
        [--namespace heater2]   # a layout for the loop (or heater) in that ROS namespace

Plots of a recording or of the live view (ewh_control.foxglove.node): tank temperatures with the
comfort band, element power, net power (Eq. 5) with the month peak, MMP (Eq. 1) and bill to date
(Eq. 3). A record is a Float64MultiArray, so a field is `data[i]` at its index in the contract
(msg_schemas.contract); building the paths from the contract keeps them right when it changes.
Three user scripts derive what no topic carries: the comfort band (the shipped defaults, Eq. 10;
edit the script if you run another band), the element power of the simulation or the real heater,
and the net power of each step with the month peak, joined by stamp_s.

Every plot's x-axis is the simulated stamp_s [s] of the messages (an XY plot, "custom" x-axis),
not the time a message was received or recorded: a recording's log_time is wall time, so three
simulated days run at full speed would fill a few seconds. Foxglove pairs a plot's x and y values
by their order, so every series of a panel comes from the x-axis' topic, or from a script that
answers each of that topic's messages once.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ewh_control.atomic import write_atomically
from ewh_sim.comfort import ComfortBand
from msg_schemas.contract import EWH_POWER, EWH_STATE, HOUSEHOLD, TARIFF, Record, namespace_of, resolve
from msg_schemas.hardware import HEATER

DEFAULT_OUT = Path(__file__).resolve().parents[2] / "docs" / "foxglove" / "ewh_layout.json"
BAND_TOPIC = "/studio_script/comfort_band"
ELEMENT_TOPIC = "/studio_script/element_power"
NET_TOPIC = "/studio_script/net_power"


def path(record: Record, field: str, ns: str = "/") -> str:
    return f"{resolve(record.topic, ns)}.data[{record.fields.index(field)}]"


def stamp(record: Record, ns: str = "/") -> str:
    return path(record, "stamp_s", ns)


def series(value: str, label: str, color: str, thin: bool = False) -> dict:
    out = {"value": value, "enabled": True, "label": label, "color": color}
    if thin:
        out["lineSize"] = 1
    return out


def plot(title: str, x_value: str, paths: list[dict], y_label: str) -> dict:
    """An XY plot of `paths` against the message path `x_value` (a stamp_s) over the whole run."""
    return {"foxglovePanelTitle": title, "paths": paths, "showLegend": True, "legendDisplay": "top",
            "showPlotValuesInLegend": True, "showXAxisLabels": True, "showYAxisLabels": True,
            "isSynced": False, "xAxisVal": "custom", "xAxisPath": {"value": x_value, "enabled": True},
            "yAxisLabel": y_label, "sidebarDimension": 240}


def band_script(band: ComfortBand, ns: str = "/") -> str:
    state = resolve(EWH_STATE.topic, ns)
    return f"""// Comfort band of the backup controller H (Eq. 10), once per tank state: edit if you run another band.
import {{ Input }} from "./types";

export const inputs = ["{state}"];
export const output = "{BAND_TOPIC}";

type Output = {{ t_min_c: number; t_max_c: number }};

export default function script(event: Input<"{state}">): Output {{
  return {{ t_min_c: {band.t_min_c:g}, t_max_c: {band.t_max_c:g} }};
}}
"""


def element_script(ns: str = "/") -> str:
    power, heater = resolve(EWH_POWER.topic, ns), resolve(HEATER.topic, ns)
    p, h = EWH_POWER.fields, HEATER.fields
    return f"""// Element power [W] with its stamp_s: the step's mean of a simulation, or what a real heater measured.
import {{ Input }} from "./types";

export const inputs = ["{power}", "{heater}"];
export const output = "{ELEMENT_TOPIC}";

type Output = {{ stamp_s: number; p_ewh_w: number }};

export default function script(event: Input<"{power}"> | Input<"{heater}">): Output {{
  const d = event.message.data;
  if (event.topic === "{power}") {{
    return {{ stamp_s: d[{p.index("stamp_s")}], p_ewh_w: d[{p.index("p_ewh_w")}] }};
  }}
  return {{ stamp_s: d[{h.index("stamp_s")}], p_ewh_w: d[{h.index("p_ewh_w")}] }};
}}
"""


def net_script(ns: str = "/") -> str:
    household, power, tariff = (resolve(r.topic, ns) for r in (HOUSEHOLD, EWH_POWER, TARIFF))
    h, p, t = HOUSEHOLD.fields, EWH_POWER.fields, TARIFF.fields
    return f"""// Net power of each step, P_net = P_EWH + P_D - P_PV (Eq. 5) [kW], and the month peak after it [kW],
// joining the step's three records by stamp_s (once all three are in, whatever their order).
import {{ Input }} from "./types";

export const inputs = ["{household}", "{power}", "{tariff}"];
export const output = "{NET_TOPIC}";

type Output = {{ stamp_s: number; net_kw: number; month_peak_kw: number }};
type Step = {{ load_minus_pv_w?: number; p_ewh_w?: number; month_peak_kw?: number }};
const steps = new Map<number, Step>();

export default function script(
  event: Input<"{household}"> | Input<"{power}"> | Input<"{tariff}">,
): Output | undefined {{
  const d = event.message.data;
  let stamp_s: number;
  let step: Step;
  if (event.topic === "{household}") {{
    stamp_s = d[{h.index("stamp_s")}];
    step = steps.get(stamp_s) ?? {{}};
    step.load_minus_pv_w = d[{h.index("load_w")}] - d[{h.index("pv_w")}];
  }} else if (event.topic === "{power}") {{
    stamp_s = d[{p.index("stamp_s")}];
    step = steps.get(stamp_s) ?? {{}};
    step.p_ewh_w = d[{p.index("p_ewh_w")}];
  }} else {{
    stamp_s = d[{t.index("stamp_s")}];
    step = steps.get(stamp_s) ?? {{}};
    step.month_peak_kw = d[{t.index("month_peak_kw")}];
  }}
  if (step.load_minus_pv_w === undefined || step.p_ewh_w === undefined || step.month_peak_kw === undefined) {{
    steps.set(stamp_s, step);
    return undefined;
  }}
  steps.delete(stamp_s);
  return {{ stamp_s, net_kw: (step.p_ewh_w + step.load_minus_pv_w) / 1000, month_peak_kw: step.month_peak_kw }};
}}
"""


def layout(band: ComfortBand = ComfortBand(), ns: str = "/") -> dict:
    """The layout as Foxglove's "Export layout" writes it (configById, userNodes, mosaic), for
    the topics in namespace `ns`."""
    panels = {
        "Plot!temperatures": plot("Tank temperatures with the comfort band [C]", stamp(EWH_STATE, ns), [
            series(path(EWH_STATE, "t_top_c", ns), "top layer t_top_c", "#e8590c"),
            series(path(EWH_STATE, "t_bottom_c", ns), "bottom layer t_bottom_c", "#1c7ed6"),
            series(path(EWH_STATE, "t_backup_c", ns), "backup sensor T_b (mid-height) t_backup_c (Eq. 10)", "#2f9e44"),
            series(f"{BAND_TOPIC}.t_min_c", f"T_min {band.t_min_c:g} C", "#868e96", thin=True),
            series(f"{BAND_TOPIC}.t_max_c", f"T_max {band.t_max_c:g} C", "#495057", thin=True),
        ], "C"),
        "Plot!element_power": plot("Element power [W]", f"{ELEMENT_TOPIC}.stamp_s", [
            series(f"{ELEMENT_TOPIC}.p_ewh_w", "p_ewh_w (simulation: mean of the step; real heater: measured)",
                   "#d6336c"),
        ], "W"),
        "Plot!net_power": plot("Net power and the month peak [kW]", f"{NET_TOPIC}.stamp_s", [
            series(f"{NET_TOPIC}.net_kw", "net power of the step (Eq. 5)", "#1c7ed6"),
            series(f"{NET_TOPIC}.month_peak_kw", "month peak month_peak_kw", "#e03131"),
        ], "kW"),
        "Plot!mmp": plot("Mean monthly peak MMP [kW] (Eq. 1)", stamp(TARIFF, ns), [
            series(path(TARIFF, "mmp_kw", ns), "MMP mmp_kw", "#f08c00"),
        ], "kW"),
        "Plot!bill": plot("Bill to date [EUR] (Eq. 3)", stamp(TARIFF, ns), [
            series(path(TARIFF, "bill_eur", ns), "bill to date bill_eur", "#2f9e44"),
        ], "EUR"),
    }
    mosaic = {"direction": "column", "splitPercentage": 36, "first": "Plot!temperatures",
              "second": {"direction": "column", "splitPercentage": 50,
                         "first": {"direction": "row", "first": "Plot!element_power", "second": "Plot!net_power"},
                         "second": {"direction": "row", "first": "Plot!mmp", "second": "Plot!bill"}}}
    return {"configById": panels, "globalVariables": {},
            "userNodes": {"comfort-band": {"name": "comfort band (Eq. 10)", "sourceCode": band_script(band, ns)},
                          "element-power": {"name": "element power", "sourceCode": element_script(ns)},
                          "net-power": {"name": "net power (Eq. 5)", "sourceCode": net_script(ns)}},
            "playbackConfig": {"speed": 1}, "layout": mosaic}


def text(ns: str = "/") -> str:
    return json.dumps(layout(ns=ns), indent=2, ensure_ascii=False) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help="layout file to write")
    p.add_argument("--check", action="store_true", help="only check that --out is up to date")
    p.add_argument("--namespace", default="/", help="ROS namespace of the topics (default /)")
    args = p.parse_args(argv)
    try:
        ns = namespace_of(args.namespace)
    except ValueError as err:
        p.error(str(err))
    if args.check:
        if not args.out.is_file() or args.out.read_text() != text(ns):
            print(f"{args.out} is out of date: run python -m ewh_control.foxglove.layout", file=sys.stderr)
            return 1
        print(f"{args.out} is up to date")
        return 0
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_atomically(args.out, text(ns))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
