"""PPO training speed against the number of batched agents, this tree beside an older revision.

    .venv/bin/python bench/train_scale.py [--old 5685317] [--agents 1,10,50,200] [--updates 3]

One measurement: UPDATES pre-training updates (a 480-step rollout of every agent on the
`training` house, then PPO.update: 8 epochs x 4 minibatches) after one warm-up update, as
ewh_control.learning.train runs them, in a fresh process with one torch thread. Figures: CPU
time (process_time, steadier than wall time on a shared machine) and wall time per update, and
env-steps/s = agents x 480 / CPU time per update. Each agent count runs for this tree and for
the OLD revision (git archive into a temporary folder; the default is the last revision before
the training speed-up) one after the other, so machine drift enters both alike.

The grid-equivalent time is what `make experiment` costs with that many seeds per actor, from
these per-update figures: 15 years of pre-training (1095 updates of A agents) plus the online
test year on 5 houses (73 updates of 5 A agents), for the slower of the two actors (each runs in
its own worker process, one per core); the baselines run beside them. Prints only.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PRETRAIN_UPDATES = 1095  # 15 years of 35,040 quarters in 480-step rollouts
TEST_UPDATES = 73        # one year
TEST_HOUSES = 5

_WORKER = """
import json, sys, time
sys.path.insert(0, sys.argv[1])
import torch
from ewh_control.learning.env import EWHVecEnv
from ewh_control.learning.ppo import PPO, PPOConfig
from ewh_control.learning.train import collect
from ewh_sim.comfort import ComfortBand
from ewh_sim.datasets import builtin_house
torch.set_num_threads(1)
actor, n_agents, updates = sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
cfg = PPOConfig(actor=actor)
env = EWHVecEnv([builtin_house("training")] * n_agents)
ppo = PPO(cfg, ComfortBand(), list(range(n_agents)))
ppo.update(*collect(ppo, env, cfg.rollout_steps)[:2])  # warm-up
cpu, wall = time.process_time(), time.perf_counter()
for _ in range(updates):
    ppo.update(*collect(ppo, env, cfg.rollout_steps)[:2])
print(json.dumps({"cpu_s": (time.process_time() - cpu) / updates,
                  "wall_s": (time.perf_counter() - wall) / updates}))
"""


def measure(tree: Path, actor: str, n_agents: int, updates: int) -> dict:
    """CPU and wall seconds per update of `tree`'s trainer, in a fresh process."""
    out = subprocess.run([sys.executable, "-c", _WORKER, str(tree), actor, str(n_agents),
                          str(updates)], check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--old", default="5685317", help="git revision to compare with ('' skips it)")
    p.add_argument("--agents", default="1,10,50,200")
    p.add_argument("--updates", type=int, default=3, help="timed updates per measurement")
    args = p.parse_args()
    agents = sorted({int(a) for a in args.agents.split(",")} | {10, 50})  # the grid needs 10, 50
    with tempfile.TemporaryDirectory() as tmp:
        trees = {"new": ROOT}
        if args.old:
            archive = subprocess.run(["git", "-C", str(ROOT), "archive", args.old],
                                     check=True, capture_output=True).stdout
            subprocess.run(["tar", "-x", "-C", tmp], input=archive, check=True)
            trees["old"] = Path(tmp)
        per = {}  # (tree, actor, agents) -> figures
        for actor in ("expert", "fc"):
            for n in agents:
                for name, tree in trees.items():  # interleaved: old and new back to back
                    per[name, actor, n] = measure(tree, actor, n, args.updates)
    print(f"PPO pre-training updates (480-step rollout + 8 x 4 minibatches), {args.updates} timed "
          f"per row; CPU s per update (wall s), env-steps/s from CPU time")
    print(f"{'actor':7s} {'agents':>6s} " + " ".join(f"{name + ' s/update':>22s} {name + ' steps/s':>13s}"
                                                  for name in trees))
    for actor in ("expert", "fc"):
        for n in agents:
            cells = []
            for name in trees:
                f = per[name, actor, n]
                cells.append(f"{f['cpu_s']:10.3f} ({f['wall_s']:8.3f}) {n * 480 / f['cpu_s']:13,.0f}")
            years = PRETRAIN_UPDATES * per["new", actor, n]["cpu_s"] / 60
            print(f"{actor:7s} {n:6d} " + " ".join(f"{c:>36s}" for c in cells)
                  + f"   15-year pre-training: {years:6.1f} min")
    print("grid-equivalent time (CPU s of the slower actor's worker: 1095 pre-training updates of "
          "A agents + 73 test updates of 5 A agents)")
    for n in agents:
        if 5 * n not in agents:
            continue
        row = []
        for name in trees:
            worst = max(PRETRAIN_UPDATES * per[name, a, n]["cpu_s"]
                        + TEST_UPDATES * per[name, a, 5 * n]["cpu_s"] for a in ("expert", "fc"))
            row.append(f"{name} {worst:8.0f} s")
        print(f"  {n:4d} seeds x {TEST_HOUSES} houses: " + "   ".join(row))


if __name__ == "__main__":
    main()
