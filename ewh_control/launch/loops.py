"""Several namespaced loops side by side on one ROS domain: one launcher process per namespace.

`simulate --namespaces heater1 heater2` (or `--loops 2`) starts `simulate ... --namespaces NS`
once per namespace, with the user's other options, and prints each one's output line by line
prefixed `[NS]`: its own summary, run folder and checks. The loops share the domain but no
topic (every name, the clock's too, resolves in the loop's namespace), so each loop's result is
the one it has alone. SIGINT/SIGTERM stop every loop cleanly (each summarizes what ran). The
exit status is the highest of the loops'; `--json FILE` holds {namespace: summary or null}.
With `--foxglove PORT` the k-th loop (from 0) serves its topics on PORT + k (0: free ports).

`loop_limit` says how many loops the machine holds: every process of a loop is one DDS
participant, and Fast DDS's default port mapping gives a domain 120 participant ids (beyond,
ports run into the next domain's); and each loop takes memory (LOOP_MEMORY_MB) of what the
kernel says is available. More loops than that are refused before any starts.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

from ewh_control.atomic import write_json_atomically
from msg_schemas.discovery import MAX_PARTICIPANTS

# Memory of one loop (MB), measured as the proportional set size (PSS, /proc/PID/smaps_rollup)
# of its processes during a 30-day ppo run on Linux x86_64 (docs/running.md): the launcher
# 74, plant 128, agent 67, playback 49, recorder 43, tariff monitor 38, i.e. ~400 as separate
# processes; 175 in one process.
LOOP_MEMORY_MB = {"separate processes": 400, "one process": 175}


def available_memory_mb(meminfo: Path = Path("/proc/meminfo")) -> int | None:
    """MemAvailable (MB): the kernel's estimate of what new processes can take; None if unknown."""
    try:
        for line in meminfo.read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) // 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def loop_limit(processes: int, one_process: bool, memory_mb: int | None) -> tuple[int, str]:
    """The most loops this machine holds side by side on one domain, and why: `processes` per
    loop (DDS participants; 1 with `one_process`), `memory_mb` available (None: not known)."""
    participants = 1 if one_process else processes
    limits = [(MAX_PARTICIPANTS // participants,
               f"each loop is {participants} process(es), a DDS participant each, and Fast DDS's "
               f"default port mapping gives a ROS domain {MAX_PARTICIPANTS} participant ids")]
    mode = "one process" if one_process else "separate processes"
    if memory_mb is not None:
        limits.append((memory_mb // LOOP_MEMORY_MB[mode],
                       f"each loop ({mode}) takes about {LOOP_MEMORY_MB[mode]} MB and this machine has "
                       f"{memory_mb} MB available (MemAvailable)"))
    return min(limits)


def child_argv(argv: list[str], namespace: str, json_path: Path, foxglove: int | None = None) -> list[str]:
    """The launcher options of one loop: the user's, minus --loops, plus its namespace; the
    options added last win over the user's (--namespaces, --json)."""
    out, skip = [], False
    for token in argv:
        name = token.split("=", 1)[0]
        if skip:
            skip = False
        elif len(name) >= 5 and "--loops".startswith(name):  # argparse takes an abbreviation too
            skip = "=" not in token
        else:
            out.append(token)
    own = ["--foxglove", str(foxglove)] if foxglove is not None else []
    return [*out, "--namespaces", namespace, "--json", str(json_path), "--no-progress", *own]


def _relay(stream, prefix: str, out) -> None:
    for line in stream:
        out.write(f"{prefix}{line}")
        out.flush()


def run_loops(argv: list[str], namespaces: list[str], json_path: Path | None,
              foxglove: int | None = None) -> int:
    """Run one launcher per namespace until all end; the highest exit status."""
    from msg_schemas.rosnode import stop_on_signals

    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[2])  # the checkout (or site-packages) holding ewh_control
    env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
    with tempfile.TemporaryDirectory(prefix="ewh_loops_") as tmp, stop_on_signals() as stop:
        paths = {ns: Path(tmp) / f"{k}.json" for k, ns in enumerate(namespaces)}
        children, relays = {}, []
        for k, ns in enumerate(namespaces):
            port = None if foxglove is None else foxglove + k if foxglove else 0
            # own process group: a Ctrl-C reaches this process, which stops each loop in turn
            child = subprocess.Popen([sys.executable, "-m", "ewh_control.launch.single",
                                      *child_argv(argv, ns, paths[ns], port)], env=env, text=True,
                                     stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, process_group=0)
            children[ns] = child
            for stream, out in ((child.stdout, sys.stdout), (child.stderr, sys.stderr)):
                relays.append(threading.Thread(target=_relay, args=(stream, f"[{ns}] ", out), daemon=True))
                relays[-1].start()
        print(f"running {len(namespaces)} loops: {', '.join(namespaces)}", flush=True)
        interrupted = False
        while any(c.poll() is None for c in children.values()):
            if stop.wait(0.2) and not interrupted:
                interrupted = True
                for child in children.values():   # SIGTERM: see launch.stop_processes
                    if child.poll() is None:
                        child.send_signal(signal.SIGTERM)
        for relay in relays:
            relay.join()
        # a launcher ended by a signal before it handled any: 128 + the signal, as shells say
        codes = {ns: c.returncode if c.returncode >= 0 else 128 - c.returncode for ns, c in children.items()}
        summaries = {ns: json.loads(p.read_text()) if p.exists() else None for ns, p in paths.items()}
    print("loops ended: " + ", ".join(f"{ns} status {code}" for ns, code in codes.items()))
    if json_path is not None:
        try:
            write_json_atomically(json_path, summaries)
        except OSError as err:
            print(f"error: cannot write {json_path}: {err.strerror}", file=sys.stderr)
            return max(1, *codes.values())
    return max(codes.values())
