"""A teacher for the actor (issue #24): imitate the perfect-foresight optimum before PPO.

The optimum (ewh_control.planning.optimum) knows the training year's PV, load and draws; the
actor sees only what a real agent has (Eq. 16, and the net load with PPOConfig.actor_net_load).
Behaviour cloning fits the actor's P(u=1) to the optimum's commands along the optimum's own
trajectory through the plant (the backup H, Eq. 10, where it decides, is left out of the loss:
the actor's final neuron decides there anyway). PPO's pre-training then starts from these
weights instead of from scratch (PPOConfig.teacher_epochs; 0, the paper's, skips it).

The schedule comes from outside this room (planning realises its schedules in learning's env,
so learning does not import planning): the optimum CLI's schedule.csv
(`python -m ewh_control.planning.optimum --house training --out DIR`, then the trainer's
`--teacher-schedule DIR/training/schedule.csv`), or the experiment grid's optimum cache.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from ewh_control.learning.config import PPOConfig
from ewh_control.learning.env import actor_input, config_env
from ewh_sim.comfort import ComfortBand
from ewh_sim.household import HouseholdData

BATCH = 1024  # samples per behaviour-cloning step


def read_schedule(path: str | Path, house: HouseholdData) -> np.ndarray:
    """The u column (int8) of a schedule.csv (`stamp_s,u`, one row per step of `house`, as the
    optimum CLI writes it); ValueError naming the file and row of anything else."""
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except OSError as err:
        raise ValueError(f"teacher schedule {path}: {err.strerror}") from None
    if not lines or lines[0].strip() != "stamp_s,u":
        raise ValueError(f"teacher schedule {path}: the header must be 'stamp_s,u'")
    if len(lines) - 1 != len(house):
        raise ValueError(f"teacher schedule {path}: {len(lines) - 1} rows, {house.name} has {len(house)} steps")
    u = np.empty(len(house), np.int8)
    for k, line in enumerate(lines[1:]):
        stamp, _, value = line.partition(",")
        expected = house.start_s + house.step_s * k
        if value.strip() not in ("0", "1") or not stamp.strip().lstrip("-").isdigit() or int(stamp) != expected:
            raise ValueError(f"teacher schedule {path}, row {k + 2}: expected '{expected:.0f},0' or "
                             f"'{expected:.0f},1' (the steps of {house.name}), got {line!r}")
        u[k] = int(value)
    return u


def teacher_samples(house: HouseholdData, cfg: PPOConfig, band: ComfortBand,
                    schedule: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(actor inputs (n, 5 or 6) float32, the applied u (n,) float32) along one year of `house`
    under the optimum's `schedule` (u per step) through the env, the backup H on top."""
    schedule = np.asarray(schedule, dtype=np.int8)
    env = config_env([house], cfg, band)  # the floor observes only: the schedule acts
    x = np.empty((env.n_steps, 5 + cfg.actor_net_load), np.float32)
    u = np.empty(env.n_steps, np.float32)
    for k in range(env.n_steps):
        x[k] = actor_input(env.state(), band, cfg.actor_net_load)[0]
        u[k] = env.step(schedule[k:k + 1]).u[0]
    return x, u


def imitate(ppo, x: np.ndarray, u: np.ndarray, epochs: int, seed: int = 0, batch: int = BATCH) -> np.ndarray:
    """`epochs` passes of behaviour cloning of every agent's actor on (x, u): binary cross-entropy
    of P(u=1) on the states the backup leaves free, Adam at the config's learning rate; with
    ppo.share_hour_heads the expert's hourly output layers stay one (their gradients averaged).
    Returns each agent's share of free states where its greedy action is the teacher's."""
    actor = ppo.model.actor
    optimizer = torch.optim.Adam(actor.parameters(), lr=ppo.cfg.learning_rate, eps=ppo.cfg.adam_eps)
    xs, us = torch.from_numpy(x), torch.from_numpy(u)
    g = torch.Generator().manual_seed(seed)
    for _ in range(epochs):
        for idx in torch.randperm(len(us), generator=g).split(batch):
            logit, forced = actor(xs[idx].expand(ppo.n_agents, -1, -1))
            target = us[idx].expand(ppo.n_agents, -1)
            free = (forced < 0).float()
            loss = (F.binary_cross_entropy_with_logits(logit, target, reduction="none") * free).sum(1)
            optimizer.zero_grad()
            (loss / free.sum(1).clamp(min=1)).sum().backward()  # per agent: mean over its free states
            if ppo.share_hour_heads:
                for p in actor.layers[2].parameters():
                    p.grad[:] = p.grad.mean(1, keepdim=True)
            optimizer.step()
    with torch.no_grad():
        logit, forced = actor(xs.expand(ppo.n_agents, -1, -1))
        free = forced < 0
        agree = ((logit >= 0).float() == us) & free
        return (agree.sum(1) / free.sum(1).clamp(min=1)).numpy()
