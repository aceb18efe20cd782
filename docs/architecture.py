"""Draw docs/architecture.png: the nodes and topics of one control step, and the package layers.

    .venv/bin/python docs/architecture.py [--out docs/architecture.png]
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import FancyBboxPatch  # noqa: E402

NODE, TOPIC, PKG = "#d8e8f8", "#fdf1d0", "#e4f2e0"


def box(ax, x, y, w, h, text, color, size=9, weight="normal"):
    ax.add_patch(FancyBboxPatch((x - w / 2, y - h / 2), w, h, boxstyle="round,pad=0.02,rounding_size=0.08",
                                fc=color, ec="#444444", lw=1.0))
    ax.text(x, y, text, ha="center", va="center", fontsize=size, weight=weight)


def arrow(ax, start, end, text="", color="#333333", rad=0.0, style="-|>"):
    ax.annotate("", xy=end, xytext=start, arrowprops=dict(arrowstyle=style, color=color, lw=1.2,
                                                          shrinkA=2, shrinkB=2,
                                                          connectionstyle=f"arc3,rad={rad}"))
    if text:
        ax.text((start[0] + end[0]) / 2, (start[1] + end[1]) / 2, text, fontsize=7.5, color=color,
                ha="center", va="center", backgroundcolor="white")


def nodes_and_topics(ax) -> None:
    ax.set_title("One control step k (simulated time, lockstep)", fontsize=11, weight="bold")
    w, h = 1.9, 0.62
    plant, playback = (1.2, 5.0), (1.2, 2.3)
    agent, monitor = (6.8, 5.0), (6.8, 1.2)
    box(ax, *plant, w, h + 0.25, "plant\n(ewh_sim)\nPlantLoop", NODE, weight="bold")
    box(ax, *playback, w, h + 0.1, "playback\n(ewh_sim)", NODE, weight="bold")
    box(ax, *agent, w, h + 0.25, "agent\n(ewh_control)\nLockstepAgent", NODE, weight="bold")
    box(ax, *monitor, w, h + 0.1, "tariff_monitor\n(tariff_monitor)\nLockstepMetering", NODE, weight="bold")
    tw, th = 1.75, 0.42
    clock, state = (1.2, 3.65), (4.0, 5.55)
    command, inputs = (4.0, 4.45), (4.0, 2.3)
    power, summary = (4.0, 1.2), (6.8, 0.1)
    for (x, y), name in ((clock, "/clock"), (state, "/ewh/state"), (command, "/ewh/command"),
                         (inputs, "/household/inputs"), (power, "/ewh/power"), (summary, "/tariff/summary")):
        box(ax, x, y, tw, th, name, TOPIC, size=8.5)
    arrow(ax, (plant[0], plant[1] - 0.55), (clock[0], clock[1] + 0.22), "1")
    arrow(ax, (clock[0], clock[1] - 0.22), (playback[0], playback[1] + 0.4))
    arrow(ax, (plant[0] + 0.95, plant[1] + 0.3), (state[0] - 0.88, state[1]), "1")
    arrow(ax, (state[0] + 0.88, state[1]), (agent[0] - 0.95, agent[1] + 0.3))
    arrow(ax, (playback[0] + 0.95, playback[1]), (inputs[0] - 0.88, inputs[1]), "2")
    arrow(ax, (inputs[0] + 0.88, inputs[1] + 0.1), (agent[0] - 0.6, agent[1] - 0.55))
    arrow(ax, (inputs[0] + 0.88, inputs[1] - 0.1), (monitor[0] - 0.6, monitor[1] + 0.4))
    arrow(ax, (inputs[0] - 0.6, inputs[1] + 0.21), (plant[0] + 0.75, plant[1] - 0.55), "draw_l")
    arrow(ax, (agent[0] - 0.95, agent[1] - 0.2), (command[0] + 0.88, command[1]), "3")
    arrow(ax, (command[0] - 0.88, command[1]), (plant[0] + 0.95, plant[1] - 0.3))
    arrow(ax, (plant[0] + 0.35, plant[1] - 0.55), (power[0] - 0.88, power[1] + 0.1), "4")
    arrow(ax, (power[0] + 0.88, power[1]), (monitor[0] - 0.95, monitor[1]), "5")
    arrow(ax, (power[0] + 0.6, power[1] + 0.21), (agent[0] - 0.2, agent[1] - 0.55), "if learning",
          color="#888888")
    arrow(ax, (monitor[0], monitor[1] - 0.4), (summary[0], summary[1] + 0.22))
    ax.text(0.2, -0.55, "1 plant: /clock = t_k and the state at t_k   2 playback: the step's PV, load, draw\n"
            "3 agent: decide() = controller + backup H (Eq. 10)   4 plant: integrate 900 s, mean power\n"
            "5 tariff monitor: meter the quarter (Eq. 5, 6), MMP (Eq. 1), bill (Eq. 3).\n"
            "A gone agent: H decides the step; a gone playback: the run stops; a slow node is waited for.\n"
            "Recorder and collector read every topic. Each node hands what arrives to its pure core.",
            fontsize=7.5, va="top")
    ax.set_xlim(0, 8.0)
    ax.set_ylim(-1.4, 6.1)


def layers(ax) -> None:
    ax.set_title("Package layers (imports point down only)", fontsize=11, weight="bold")
    rows = [
        (4.6, [("ewh_control", "rooms, top down: launch, experiment > simulation, recording,\n"
                "foxglove, hardware > agent (core, registry, state_store, node) >\n"
                "planning > learning > control (Eq. 10), scoring (summary), atomic")]),
        (2.6, [("ewh_sim", "tank, plant, plant_loop, comfort (Eq. 10)\nhousehold data, plant and playback nodes"),
               ("tariff_monitor", "tariff (Eq. 1-3, 5, 6), metering,\nlive inputs, monitor node")]),
        (0.6, [("msg_schemas", "contract: topics, fields, QoS, convert; node framework:\n"
                "lockstep (StepJoin, StepTally), wallclock, rosnode, params, discovery")]),
    ]
    for y, packages in rows:
        n = len(packages)
        width = 7.2 / n - 0.2 * (n - 1)
        for i, (name, text) in enumerate(packages):
            x = 0.4 + width / 2 + i * (width + 0.4)
            box(ax, x, y, width, 1.3, "", PKG)
            ax.text(x, y + 0.32, name, ha="center", va="center", fontsize=10, weight="bold")
            ax.text(x, y - 0.2, text, ha="center", va="center", fontsize=7.5)
    for x in (2.2, 5.8):
        arrow(ax, (x, 3.95), (x, 3.25))
        arrow(ax, (x, 1.95), (x, 1.25))
    ax.text(0.2, -0.55, "A test (tests/test_layers.py) reads every import from the source, lazy ones\n"
            "included, and fails on an upward import or a cycle of modules or rooms. Core code (physics,\n"
            "tariff, controllers, trainer, agent core, bridge core) imports no rclpy.", fontsize=7.5, va="top")
    ax.set_xlim(0, 8.0)
    ax.set_ylim(-1.4, 6.1)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default=str(Path(__file__).with_suffix(".png")))
    args = p.parse_args(argv)
    fig, (left, right) = plt.subplots(1, 2, figsize=(15, 6.2))
    for ax in (left, right):
        ax.axis("off")
    nodes_and_topics(left)
    layers(right)
    fig.tight_layout()
    out = Path(args.out)
    fd, tmp = tempfile.mkstemp(dir=out.parent, suffix=".png")
    os.close(fd)
    fig.savefig(tmp, dpi=110)
    os.replace(tmp, out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
