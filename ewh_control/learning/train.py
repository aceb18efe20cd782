"""Pre-training and online test phase of the PPO agents (paper Sec. 3.1), resumable.

    python -m ewh_control.learning.train --run-dir runs/expert --seeds 0 1 2 --test-houses house1 house2

Phase 1 (pre-training): one agent per seed learns on the `training` year, looped
`pretrain_years` times (15 in the paper). Phase 2 (test): every (seed, test house) pair starts from
that seed's pre-trained weights (fresh Adam) and keeps learning online for `test_years` on the
test house; its year is metered with the tariff monitor's own TariffMeter (Eq. 1-3) next to the
hysteresis baseline HC on the same house. All agents of a phase run in one batch (ewh_control.learning.ppo).

Checkpoints (safetensors only: weights, Adam state, generator states, environment state, step
counter, test-phase element powers; a JSON header with the configuration and architecture; a SHA-256 over
all tensors) are written atomically every K updates to RUN_DIR/checkpoint.safetensors. Re-running
the same command resumes from it and gives bit-identical results to an uninterrupted run.
Outputs: RUN_DIR/pretrained.safetensors, RUN_DIR/final.safetensors (with `greedy.*`, the traces of
the pre-trained actors acting greedily on the test houses without learning), RUN_DIR/results.json
(per agent `ppo`, `ppo_greedy` and `hc`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from ewh_control.atomic import write_atomically
from ewh_control.control.rules import HysteresisController
from ewh_control.learning.checkpoint import FORMAT, CheckpointError, load_checkpoint, read_checkpoint, save_checkpoint
from ewh_control.learning.env import (
    EWHVecEnv,
    actor_input,
    comfort_floor,
    config_env,
    new_trace,
    record_step,
    run_controllers,
)
from ewh_control.learning.mdp import reward_kw
from ewh_control.learning.ppo import PPO, PPOConfig, Rollout
from ewh_control.learning.rollout import RolloutBuilder, agent_view
from ewh_control.learning.teacher import imitate, read_schedule, teacher_samples
from ewh_sim.comfort import ComfortBand
from ewh_sim.datasets import builtin_house
from tariff_monitor.tariff import TariffMeter

CHECKPOINT = "checkpoint.safetensors"
PRETRAINED = "pretrained.safetensors"
FINAL = "final.safetensors"
RESULTS = "results.json"
# PPO.update's per-agent statistics, kept per update (checkpointed; summarised in results.json)
UPDATE_STATS = ("approx_kl", "clip_frac", "explained_variance", "policy_loss", "value_loss", "entropy",
                "free_entropy", "forced_frac")


@dataclass(frozen=True)
class RunSpec:
    """What to run (not how to learn: that is PPOConfig)."""

    run_dir: str
    seeds: tuple[int, ...] = (0,)
    train_house: str = "training"
    test_houses: tuple[str, ...] = ("house1",)
    days: int | None = None           # cut every house to its first `days` days (quick runs)
    checkpoint_every_updates: int = 50


# --- Checkpoint compatibility ----------------------------------------------------------------

def _check_compatible(path: Path, meta: dict, cfg: PPOConfig, run: RunSpec | None) -> None:
    """Same architecture (else the weights cannot load) and, to resume, the same run and config."""
    if meta["architecture"] != cfg.architecture():
        raise CheckpointError(f"{path}: wrong architecture {meta['architecture']}, this run needs "
                              f"{cfg.architecture()}")
    expected = {"config": asdict(cfg)}
    if run is not None:
        expected["run"] = _run_key(run)
    for key, value in expected.items():
        # a field added since the file was written is at its default there (every lever's default
        # is the paper's, the behaviour before the field existed)
        stored = {**asdict(PPOConfig()), **meta[key]} if key == "config" else meta[key]
        diff = sorted(k for k in set(value) | set(stored) if value.get(k) != stored.get(k))
        if diff:
            raise CheckpointError(f"{path}: written by a run with other {key} values for {diff}; "
                                  f"use another --run-dir or the same options")


def check_finished_run(run_dir: Path, cfg: PPOConfig, run: RunSpec, hint: str = "") -> None:
    """CheckpointError (ending in `hint`) unless the finished run in `run_dir` was trained with
    `cfg` and `run`: a cached result of other options must not stand for these (the grid's cache)."""
    try:
        _check_compatible(run_dir / FINAL, read_checkpoint(run_dir / FINAL)[1], cfg, run)
    except CheckpointError as err:
        raise CheckpointError(f"{err} ({hint})" if hint else str(err)) from None


def _run_key(run: RunSpec) -> dict:
    key = asdict(run)
    key.pop("run_dir")
    key.pop("checkpoint_every_updates")  # how often to save does not change the results
    key["seeds"], key["test_houses"] = list(run.seeds), list(run.test_houses)
    return key


# --- Rollout ----------------------------------------------------------------------------------

def collect(ppo: PPO, env: EWHVecEnv, n_steps: int,
            cold_penalty: np.ndarray | None = None) -> tuple[Rollout, torch.Tensor, dict]:
    """n_steps of every env under each agent's stochastic policy, and what happened in them.

    The env applies the backup H to the sampled u (Eq. 10); PPO learns from the policy's own u,
    rewarded with the env's reward minus `cold_penalty` (per agent, PPO-Lagrangian's lambda) at
    each cold-draw step. Returns the rollout, V of the state after it (for GAE), and the
    TRACE_FIELDS arrays (N envs, n_steps): T_b at the step's start, applied u, P_EWH and the
    outlet temperature, plus `cold_draw` (1 at a cold-draw step). The env's comfort floor
    (env.comfort_floor) is ORed into the sampled u (PPO still learns from its own u, as under H).
    """
    builder = RolloutBuilder(ppo, n_steps, env.n // ppo.n_agents)
    trace = new_trace(env.n, n_steps)
    trace["cold_draw"] = np.zeros((env.n, n_steps))
    per_env = None if cold_penalty is None else np.repeat(cold_penalty, env.n // ppo.n_agents)
    for k in range(n_steps):
        t_backup_c = env.tank.t_backup_c
        u = builder.act(env.state())
        out = env.step(np.maximum(u, comfort_floor(env)))
        builder.reward(out.reward_kw if per_env is None else out.reward_kw - per_env * out.cold_draw)
        record_step(trace, k, t_backup_c, out)
        trace["cold_draw"][:, k] = out.cold_draw
    return (*builder.finish(env.state()), trace)


def lagrange_step(lam: np.ndarray, cold_rate: np.ndarray, target_rate: float, cfg: PPOConfig) -> np.ndarray:
    """PPO-Lagrangian's dual ascent on lambda >= 0 (PPOConfig.comfort_lagrangian): up while an
    agent's cold-draw rate is above the target, down while below, clipped to [0, lambda_max]."""
    step = cfg.comfort_lambda_lr * (np.asarray(cold_rate, dtype=float) / target_rate - 1.0)
    return np.clip(lam + step, 0.0, cfg.comfort_lambda_max)


# --- Phases -----------------------------------------------------------------------------------

@dataclass
class Phase:
    """One phase's agents, data and progress; everything a checkpoint must restore."""

    name: str
    ppo: PPO
    env: EWHVecEnv
    total_steps: int
    update: int = 0
    reward_history: list = field(default_factory=list)  # mean reward per update, per agent
    stats: dict[str, list] = field(default_factory=lambda: {k: [] for k in UPDATE_STATS})  # PPO.update's
    trace: dict[str, np.ndarray] | None = None  # test phase: TRACE_FIELDS per env and step
    # PPO-Lagrangian (PPOConfig.comfort_lagrangian): lambda per agent, the cold-draw rate it aims
    # at, and whether it still learns (pre-training) or stays fixed (the test phase)
    lagrange: np.ndarray | None = None
    target_rate: float = 0.0
    lagrange_learns: bool = False

    @property
    def n_updates(self) -> int:
        return -(-self.total_steps // self.ppo.cfg.rollout_steps)

    @property
    def steps_done(self) -> int:
        return min(self.update * self.ppo.cfg.rollout_steps, self.total_steps)

    def tensors(self) -> dict[str, torch.Tensor]:
        out = {f"ppo.{k}": v for k, v in self.ppo.state_tensors().items()}
        out.update({f"env.{k}": torch.from_numpy(v) for k, v in self.env.get_state().items()})
        out["reward_history"] = torch.tensor(np.array(self.reward_history, dtype=np.float64)
                                             .reshape(-1, self.ppo.n_agents))
        for name, history in self.stats.items():
            out[f"stats.{name}"] = torch.tensor(np.array(history, dtype=np.float64).reshape(-1, self.ppo.n_agents))
        for name, values in (self.trace or {}).items():
            out[f"trace.{name}"] = torch.from_numpy(values)
        if self.lagrange is not None:
            out["lagrange"] = torch.from_numpy(self.lagrange.copy())
        return out

    def restore(self, path: Path, tensors: dict[str, torch.Tensor], meta: dict) -> None:
        """This phase's state from a loaded checkpoint; CheckpointError naming `path` if a tensor
        is missing or does not fit (the header and checksum were checked on loading)."""
        missing = sorted(set(self.tensors()) - set(tensors))  # what this phase writes, bar Adam's
        if missing:
            raise CheckpointError(f"{path}: no tensor {', '.join(missing)} for the {self.name} phase")
        try:
            self._restore(tensors, meta)
        except (KeyError, ValueError, RuntimeError, IndexError) as err:
            raise CheckpointError(f"{path}: {self.name} state does not fit this run ({err})") from None

    def _restore(self, tensors: dict[str, torch.Tensor], meta: dict) -> None:
        self.ppo.load_state_tensors({k[4:]: v for k, v in tensors.items() if k.startswith("ppo.")})
        self.env.set_state({k[4:]: v.numpy() for k, v in tensors.items() if k.startswith("env.")})
        self.reward_history = [row for row in tensors["reward_history"].numpy()]
        missing = np.full((len(self.reward_history), self.ppo.n_agents), np.nan)  # an older checkpoint
        self.stats = {name: list(tensors[f"stats.{name}"].numpy() if f"stats.{name}" in tensors else missing)
                      for name in UPDATE_STATS}
        if self.trace is not None:
            self.trace = {name: tensors[f"trace.{name}"].numpy().copy() for name in self.trace}
        if self.lagrange is not None:
            self.lagrange = tensors["lagrange"].numpy().astype(float).copy()
        self.update = int(meta["update"])


def _houses(names: list[str], days: int | None, envs_per_agent: int):
    cache = {n: builtin_house(n, days=days) for n in set(names)}
    return [cache[n] for n in names for _ in range(envs_per_agent)]


def _meta(phase: Phase, cfg: PPOConfig, run: RunSpec, band: ComfortBand, agents: list[dict]) -> dict:
    return {"format": FORMAT, "phase": phase.name, "update": phase.update,
            "steps_done": phase.steps_done, "config": asdict(cfg), "architecture": cfg.architecture(),
            "band": asdict(band), "run": _run_key(run), "agents": agents}


@dataclass(frozen=True)
class Progress:
    """How the phases show their tqdm bar (several trainers can share one terminal)."""

    enabled: bool = True
    position: int = 0
    label: str = ""


def _run_phase(phase: Phase, cfg: PPOConfig, run: RunSpec, band: ComfortBand, agents: list[dict],
               progress: Progress, budget: list[int | None]) -> bool:
    """Update until the phase is done (True) or the update budget of this invocation is spent."""
    path = Path(run.run_dir) / CHECKPOINT
    a_n = phase.ppo.n_agents
    bar = tqdm(total=phase.total_steps * phase.env.n, initial=phase.steps_done * phase.env.n,
               desc=progress.label + phase.name, unit="step", unit_scale=True,
               disable=not progress.enabled, position=progress.position, dynamic_ncols=True)
    with bar:
        while phase.update < phase.n_updates:
            if budget[0] is not None and budget[0] <= 0:
                return False
            start = phase.steps_done
            n = min(cfg.rollout_steps, phase.total_steps - start)
            rollout, next_value, trace = collect(phase.ppo, phase.env, n, phase.lagrange)
            stats = phase.ppo.update(rollout, next_value)
            if phase.lagrange_learns:
                rate = trace["cold_draw"].reshape(a_n, -1).mean(1)
                phase.lagrange = lagrange_step(phase.lagrange, rate, phase.target_rate, cfg)
            phase.reward_history.append(rollout.reward_kw.mean((0, 2)).numpy().astype(np.float64))
            for name in UPDATE_STATS:
                phase.stats[name].append(stats[name].astype(np.float64))
            for name, values in (phase.trace or {}).items():
                values[:, start:start + n] = trace[name]
            phase.update += 1
            if budget[0] is not None:
                budget[0] -= 1
            if (phase.update % run.checkpoint_every_updates == 0 or phase.update == phase.n_updates
                    or budget[0] == 0):
                save_checkpoint(path, phase.tensors(), _meta(phase, cfg, run, band, agents))
            bar.update(n * phase.env.n)
            bar.set_postfix(agents=a_n, reward_kw=f"{float(phase.reward_history[-1].mean()):+.3f}",
                            kl=f"{float(stats['approx_kl'].mean()):.4f}",
                            clip=f"{float(stats['clip_frac'].mean()):.3f}",
                            ev=f"{float(np.nanmean(stats['explained_variance'])):.2f}",
                            entropy=f"{float(stats['entropy'].mean()):.3f}")
    return True


def _pretrain_phase(cfg: PPOConfig, run: RunSpec, band: ComfortBand) -> tuple[Phase, list[dict]]:
    houses = _houses([run.train_house] * len(run.seeds), run.days, cfg.envs_per_agent)
    env = config_env(houses, cfg, band)
    agents = [{"seed": s, "house": run.train_house} for s in run.seeds]
    ppo = PPO(cfg, band, list(run.seeds))
    ppo.share_hour_heads = cfg.actor == "expert" and cfg.expert_pretrain_shared_head  # pre-training only
    phase = Phase("pretrain", ppo, env, int(round(cfg.pretrain_years * env.n_steps)))
    if cfg.comfort_lagrangian:
        phase.lagrange, phase.lagrange_learns = np.zeros(len(run.seeds)), True
        phase.target_rate = cfg.comfort_target_ratio * hc_cold_draw_rate(houses[0], band)
    return phase, agents


def _teach(ppo: PPO, cfg: PPOConfig, run: RunSpec, band: ComfortBand, schedule: np.ndarray) -> None:
    """Behaviour cloning of the optimum's `schedule` of the training house before pre-training
    (PPOConfig.teacher_epochs)."""
    house = builtin_house(run.train_house, days=run.days)
    x, u = teacher_samples(house, cfg, band, schedule)
    agree = imitate(ppo, x, u, cfg.teacher_epochs, seed=run.seeds[0])
    print(f"teacher: the actors take the optimum's command in {100 * agree.min():.1f}-"
          f"{100 * agree.max():.1f} % of the free states of {run.train_house}", file=sys.stderr)


def hc_cold_draw_rate(house, band: ComfortBand) -> float:
    """HC's cold-draw steps per step over one data year of `house` (PPO-Lagrangian's yardstick);
    at least one per year, so the target stays positive on a house where HC is never cold."""
    env = EWHVecEnv([house], band=band)
    trace = run_controllers(env, [HysteresisController()], env.n_steps)
    cold = np.sum((env.draw_l[0] > 0) & (trace["t_outlet_c"][0] < band.t_min_c))
    return max(float(cold), 1.0) / env.n_steps


def _test_phase(cfg: PPOConfig, run: RunSpec, band: ComfortBand,
                pretrained: dict[str, torch.Tensor]) -> tuple[Phase, list[dict]]:
    """One agent per (seed, house), seed-major, from that seed's pre-trained weights."""
    agents = [{"seed": s, "house": h, "pretrained_agent": i, "sampling_seed": s * 1009 + 1 + j}
              for i, s in enumerate(run.seeds) for j, h in enumerate(run.test_houses)]
    env = config_env(_houses([a["house"] for a in agents], run.days, cfg.envs_per_agent), cfg, band)
    # Test-phase generators are seeded apart from pre-training's (same seed, other stream).
    ppo = PPO(cfg, band, [a["sampling_seed"] for a in agents])
    rows = torch.tensor([a["pretrained_agent"] for a in agents])
    ppo.load_state_tensors({k: v.index_select(0, rows) for k, v in pretrained.items()
                            if k.startswith("model.")}, weights_only=True)
    total = int(round(cfg.test_years * env.n_steps))
    phase = Phase("test", ppo, env, total, trace=new_trace(env.n, total))
    if cfg.comfort_lagrangian:  # each agent keeps its pre-trained lambda, fixed
        phase.lagrange = pretrained["lagrange"].numpy()[rows.numpy()].astype(float)
    return phase, agents


def greedy_traces(cfg: PPOConfig, run: RunSpec, band: ComfortBand, agents: list[dict],
                  pretrained: dict[str, torch.Tensor], n_steps: int) -> dict[str, np.ndarray]:
    """TRACE_FIELDS (N envs, n_steps) of every test agent's pre-trained actor acting greedily (the
    likelier action, behind the backup H) on its test house without learning, as the agent node
    runs a checkpoint: the deterministic counterpart of the stochastic online test year."""
    env = config_env(_houses([a["house"] for a in agents], run.days, cfg.envs_per_agent), cfg, band)
    ppo = PPO(cfg, band, [a["sampling_seed"] for a in agents])
    rows = torch.tensor([a["pretrained_agent"] for a in agents])
    ppo.load_state_tensors({k: v.index_select(0, rows) for k, v in pretrained.items()
                            if k.startswith("model.")}, weights_only=True)
    trace = new_trace(env.n, n_steps)
    for k in range(n_steps):
        t_backup_c = env.tank.t_backup_c
        x = agent_view(actor_input(env.state(), band, cfg.actor_net_load), ppo.n_agents)
        u = ppo.act(x, greedy=True).reshape(-1).numpy().astype(np.int8)
        out = env.step(np.maximum(u, comfort_floor(env)))
        record_step(trace, k, t_backup_c, out)
    return trace


def _metrics(env: EWHVecEnv, row: int, p_ewh_w: np.ndarray, t_outlet_c: np.ndarray) -> dict:
    """Tariff monitor figures (Eq. 1-3, 6), mean reward (Eq. 4) and comfort of one env's run:
    `comfort_violations`, steps with a draw while the outlet is below T_min (as
    ewh_control.simulation.summarize counts them), and `cold_draw_l`, litres drawn while the
    outlet is below the tap's 40 C (TankParams.tap_c: the mixing valve cannot reach it)."""
    n = p_ewh_w.size
    idx = np.arange(n) % env.n_steps
    load, pv = env.load_w[row, idx], env.pv_w[row, idx]
    meter = TariffMeter(step_s=env.tank_params.step_s)
    # A run longer than the data continues the clock: loop j is shifted by j data lengths.
    loops = np.arange(n) // env.n_steps
    meter.add_many(env.stamp_s[row, idx] + loops * env.n_steps * env.tank_params.step_s,
                   p_ewh_w, load, pv)
    draw = env.draw_l[row, idx]
    drawn = draw > 0
    return {"mean_reward_kw": float(reward_kw(p_ewh_w, load, pv, env.p_c_kw).mean()),
            "bill_eur": meter.bill().total_eur, "mmp_kw": meter.mmp_kw,
            "ewh_kwh": meter.ewh_kwh, "self_consumption_ratio": meter.self_consumption_ratio,
            "comfort_violations": int(np.sum(drawn & (t_outlet_c < env.band.t_min_c))),
            "cold_draw_l": float(np.sum(draw[drawn & (t_outlet_c < env.tank_params.tap_c)]))}


def _results(test: Phase, agents: list[dict], pretrain: Phase, cfg: PPOConfig, greedy: dict[str, np.ndarray],
             cpu_s: float, resumed: bool) -> dict:
    """Per agent: its (stochastic, online-learning) test year, the greedy pre-trained actor's and
    HC's on the same house; pre-training's first and last year, and the mean PPO statistics of
    pre-training's last year and of the test phase; the process CPU of the invocation that
    finished the run (the grid's CPU budget; `resumed`: an earlier one's share is not in it)."""
    env = test.env
    e = cfg.envs_per_agent
    hc = run_controllers(env, [HysteresisController()] * env.n, test.total_steps)
    out = []
    for j, agent in enumerate(agents):
        row = j * e  # the agent's first env
        out.append({**agent, **{name: _metrics(env, row, trace["p_ewh_w"][row], trace["t_outlet_c"][row])
                                for name, trace in (("ppo", test.trace), ("ppo_greedy", greedy), ("hc", hc))}})
    history = np.array(pretrain.reward_history)
    per_year = max(1, -(-test.env.n_steps // cfg.rollout_steps))

    def mean_stats(phase: Phase, last: int) -> dict:
        return {k: np.nanmean(np.array(v[-last:]), axis=0).tolist() for k, v in phase.stats.items()}

    return {"actor": cfg.actor, "agents": out, "cpu_s": {"finishing_invocation": cpu_s, "resumed": resumed},
            "pretrain_mean_reward_kw_first_year": history[:per_year].mean(0).tolist(),
            "pretrain_mean_reward_kw_last_year": history[-per_year:].mean(0).tolist(),
            "pretrain_update_stats_last_year": mean_stats(pretrain, per_year),
            "test_update_stats": mean_stats(test, len(test.reward_history)),
            **({"comfort_lambda": pretrain.lagrange.tolist(), "comfort_target_rate": pretrain.target_rate}
               if pretrain.lagrange is not None else {})}


def train(cfg: PPOConfig, run: RunSpec, band: ComfortBand = ComfortBand(),
          progress: bool | Progress = True, stop_after_updates: int | None = None,
          teacher_schedule: np.ndarray | None = None) -> dict | None:
    """Run or resume both phases; the results dict, or None when stopped by the update budget.
    With PPOConfig.teacher_epochs, `teacher_schedule` is the optimum's u per step of the
    training house (learning.teacher)."""
    if cfg.teacher_epochs > 0 and teacher_schedule is None:
        raise ValueError("teacher_epochs needs the optimum's schedule of the training house "
                         "(--teacher-schedule FILE: the optimum CLI's schedule.csv)")
    if isinstance(progress, bool):
        progress = Progress(enabled=progress)
    torch.set_num_threads(1)
    run_dir = Path(run.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    ckpt = run_dir / CHECKPOINT
    budget = [stop_after_updates]
    stored = None
    started_cpu, resumed = time.process_time(), ckpt.exists() or (run_dir / PRETRAINED).exists()
    if ckpt.exists():
        stored = load_checkpoint(ckpt)
        _check_compatible(ckpt, stored[1], cfg, run)

    pretrain, agents = _pretrain_phase(cfg, run, band)
    if (run_dir / PRETRAINED).exists():
        pre_tensors, pre_meta = load_checkpoint(run_dir / PRETRAINED)
        _check_compatible(run_dir / PRETRAINED, pre_meta, cfg, run)
        pretrain.restore(run_dir / PRETRAINED, pre_tensors, pre_meta)
    else:
        if stored is not None and stored[1]["phase"] == "pretrain":
            pretrain.restore(ckpt, *stored)
        elif cfg.teacher_epochs > 0:  # a fresh start: the actor first imitates the optimum
            _teach(pretrain.ppo, cfg, run, band, teacher_schedule)
        if not _run_phase(pretrain, cfg, run, band, agents, progress, budget):
            return None
        save_checkpoint(run_dir / PRETRAINED, pretrain.tensors(), _meta(pretrain, cfg, run, band, agents))
    pre_weights = {k[4:]: v for k, v in pretrain.tensors().items() if k.startswith("ppo.model.")}
    if pretrain.lagrange is not None:
        pre_weights["lagrange"] = torch.from_numpy(pretrain.lagrange.copy())

    test, test_agents = _test_phase(cfg, run, band, pre_weights)
    if stored is not None and stored[1]["phase"] == "test":
        test.restore(ckpt, *stored)
    if not _run_phase(test, cfg, run, band, test_agents, progress, budget):
        return None
    greedy = greedy_traces(cfg, run, band, test_agents, pre_weights, test.total_steps)
    save_checkpoint(run_dir / FINAL, {**test.tensors(),
                                      **{f"greedy.{k}": torch.from_numpy(v) for k, v in greedy.items()}},
                    _meta(test, cfg, run, band, test_agents))
    results = _results(test, test_agents, pretrain, cfg, greedy, time.process_time() - started_cpu, resumed)
    write_atomically(run_dir / RESULTS, json.dumps(results, indent=1))
    return results


# --- Command line -----------------------------------------------------------------------------

def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m ewh_control.learning.train", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--run-dir", required=True, help="checkpoints and results go here; resumes from it")
    p.add_argument("--seeds", type=int, nargs="+", default=[0], help="one pre-trained agent per seed")
    p.add_argument("--train-house", default="training")
    p.add_argument("--test-houses", nargs="+", default=["house1"])
    p.add_argument("--days", type=int, default=None, help="use only the first DAYS days of each house")
    p.add_argument("--checkpoint-every", type=int, default=50, help="updates between checkpoints")
    p.add_argument("--stop-after-updates", type=int, default=None,
                   help="checkpoint and stop after this many updates in this invocation "
                        "(time-sliced runs); re-run to continue")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--teacher-schedule", default=None, metavar="FILE",
                   help="with --teacher-epochs: the optimum's schedule.csv of the training house "
                        "(python -m ewh_control.planning.optimum --house training --out DIR)")
    for f in dataclasses.fields(PPOConfig):
        kind = {bool: lambda s: s.lower() in ("1", "true", "yes")}.get(type(f.default), type(f.default))
        p.add_argument(f"--{f.name.replace('_', '-')}", type=kind, default=f.default,
                       help="PPOConfig." + f.name)
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    cfg = PPOConfig(**{f.name: getattr(args, f.name) for f in dataclasses.fields(PPOConfig)})
    run = RunSpec(run_dir=args.run_dir, seeds=tuple(args.seeds), train_house=args.train_house,
                  test_houses=tuple(args.test_houses), days=args.days,
                  checkpoint_every_updates=args.checkpoint_every)
    t0 = time.perf_counter()
    try:
        schedule = None
        if args.teacher_schedule is not None:
            schedule = read_schedule(args.teacher_schedule, builtin_house(run.train_house, days=run.days))
        results = train(cfg, run, progress=not args.no_progress,
                        stop_after_updates=args.stop_after_updates, teacher_schedule=schedule)
    except (CheckpointError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if results is None:
        print(f"stopped after {args.stop_after_updates} updates; re-run to resume from "
              f"{Path(args.run_dir) / CHECKPOINT}")
        return 0
    print(f"done in {time.perf_counter() - t0:.0f} s; results in {Path(args.run_dir) / RESULTS}")
    for a in results["agents"]:
        print(f"seed {a['seed']} {a['house']}: bill PPO {a['ppo']['bill_eur']:.2f} EUR "
              f"(greedy {a['ppo_greedy']['bill_eur']:.2f}) vs HC "
              f"{a['hc']['bill_eur']:.2f}, MMP {a['ppo']['mmp_kw']:.2f} vs {a['hc']['mmp_kw']:.2f} kW, "
              f"mean reward {a['ppo']['mean_reward_kw']:+.3f} vs {a['hc']['mean_reward_kw']:+.3f} kW")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
