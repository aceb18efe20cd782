"""A trainer file's actor in numpy, for the greedy agent: the same P(u=1) without torch.

The agent node acts greedily on one house and one input a step; the trainer's torch networks
(ewh_control.learning.ppo) cost it ~200 MB of resident memory and ~0.2 ms a decision
(bench/agent_decision.py).
This module redoes their forward pass in float32 numpy from the same safetensors weights, read
by the one checkpoint reader (ewh_control.learning.checkpoint: header, format, SHA-256), step by
step as ppo.FCActor / ppo.ExpertActor compute it:

- inputs Eq. 16 (T_b [C], mu [C], F_E, P_PV / F_P, t the local quarter): T_b and mu scaled to 0 at
  T_min and 1 at T_max;
- fully connected actor: (features, t / 96) -> 2 x hidden ReLU -> logit;
- expert actor: (features, t / 96) -> feature width ReLU -> hidden width ReLU, shared by all
  hours, then the output layers of the two hour centres (quarter 4h + 1.5) around t, blended
  linearly in t (or hour floor(t / 4) alone without blending); its final neuron is the backup H
  (Eq. 10): P(u=1) = 1 at T_b <= T_min, 0 at T_b >= T_max.

tests/test_numpy_policy.py checks it against the torch actor to ~1e-6 and decision for decision.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ewh_control.learning.checkpoint import CheckpointError, checkpoint_agents
from ewh_control.learning.config import N_HOURS, QUARTERS_PER_HOUR, PPOConfig
from ewh_sim.comfort import ComfortBand

QUARTERS_PER_DAY = 96  # t in 0..95; the fully connected actor sees t / 96, as ppo.FCActor


def _relu(x: np.ndarray) -> np.ndarray:
    return np.maximum(x, np.float32(0.0))


class NumpyPolicy:
    """P(u=1) of one agent's actor (`p_on` for one input, `probabilities` for many), or of A agents'
    stacked actors side by side (`agents=True`: the trainer's rollout samples through it).

    t must be a whole quarter 0..95, as mdp.quarter_of_day gives: the expert actor's two hours,
    their blend weights and their stacked weights are tabled per quarter, so a decision gathers
    nothing.
    """

    def __init__(self, cfg: PPOConfig, band: ComfortBand,
                 actor_layers: list[tuple[np.ndarray, np.ndarray]], agents: bool = False):
        """`actor_layers`: (weight (..., in, out), bias (..., out)) of the three actor layers, with
        a leading hour axis for the expert actor's output layer and, if `agents`, a leading agent
        axis before it."""
        self.kind, self.agents = cfg.actor, agents
        self.floor = cfg.floor  # the comfort floor the actor was trained with (control.comfort_floor)
        self.n_inputs = 5 + cfg.actor_net_load  # Eq. 16, then the net load (PPOConfig.actor_net_load)
        self.t_min_c, self.t_max_c = band.t_min_c, band.t_max_c
        layers = [(np.asarray(w, np.float32), np.asarray(b, np.float32)) for w, b in actor_layers]
        if not agents:  # one agent: an agent axis of 1
            layers = [(w[None], b[None]) for w, b in layers]
        if self.kind == "fc":
            self.layers = [(w, b[:, None, :]) for w, b in layers]  # bias (A, 1, out)
            return
        quarter = np.arange(QUARTERS_PER_DAY, dtype=np.float32)
        if cfg.expert_blend_hours:  # as ppo.ExpertActor: hour centres at quarter 4h + 1.5
            s = (quarter - np.float32(1.5)) / np.float32(QUARTERS_PER_HOUR)
            h0 = np.floor(s)
            w = s - h0
            h0 = h0.astype(np.int64) % N_HOURS
            hours = np.stack([h0, (h0 + 1) % N_HOURS], axis=1)  # (96, 2)
            self.mix = np.stack([1 - w, w], axis=1)
        else:
            hours = np.floor(quarter / np.float32(QUARTERS_PER_HOUR)).astype(np.int64)[:, None]
            self.mix = np.ones(hours.shape, np.float32)
        # layers 1-2 shared by all hours: weights (A, in, out), biases (A, 1, out); the output
        # layer per agent and quarter: weight (A, 96, K, in, 1), bias (A, 96, K, 1, 1) of its K hours
        w, b = layers[2]
        self.layers = [(w, b[:, None, :]) for w, b in layers[:2]] + [(w[:, hours], b[:, hours][..., None, :])]
        # p_on's views per quarter: agent 0's output weights and biases of its K hours, the blend
        w, b = self.layers[2]
        self._quarters = [(w[0, q], b[0, q], self.mix[q]) for q in range(QUARTERS_PER_DAY)]

    def p_on(self, x_actor: np.ndarray) -> float:
        """P(u=1) for one Eq. 16 input (T_b [C], mu [C], F_E, P_PV/F_P, t).

        The same float32 operations as `probabilities` (each matrix product the same BLAS call
        on the same operands), without the batch's gathers and checks: a closed-loop step asks
        this once, and the batch form's ~40 numpy calls were most of the step's time.
        tests/test_numpy_policy.py checks it against `probabilities` bit for bit.
        """
        x = np.asarray(x_actor, dtype=np.float32)
        quarter = float(x[-1]) if x.shape == (5,) else -1.0
        if self.agents or not (0.0 <= quarter < QUARTERS_PER_DAY and quarter == int(quarter)):
            return float(self.probabilities(x_actor))  # or its error
        if self.kind == "expert":
            t_b = x[0]  # the backup neuron, Eq. 10, compared in float32 as `probabilities` does
            if t_b <= self.t_min_c:
                return 1.0
            if t_b >= self.t_max_c:
                return 0.0
        scaled = (x[:2] - self.t_min_c) / (self.t_max_c - self.t_min_c)
        z = np.concatenate([scaled, x[2:4], x[4:5] / np.float32(QUARTERS_PER_DAY)])
        (w0, b0), (w1, b1) = self.layers[:2]
        z = _relu(z @ w0[0] + b0[0])
        z = _relu(z @ w1[0] + b1[0])
        if self.kind == "fc":
            w2, b2 = self.layers[2]
            return float(_sigmoid((z @ w2[0] + b2[0])[..., 0])[0])
        w, b, mix = self._quarters[int(quarter)]
        z = z[None] @ w + b  # (1, 1, in) @ (K, in, 1) -> (K, 1, 1)
        return float(_sigmoid((z[:, 0, 0] * mix).sum(keepdims=True))[0])

    def probabilities(self, x_actor: np.ndarray) -> np.ndarray:
        """P(u=1) for inputs x_actor (..., 5), shape (...); float32 as the torch actor computes it.
        With `agents`: x_actor (A, E, 5), agent a's E inputs through agent a's actor, -> (A, E).

        ValueError for a t that is not a whole quarter 0..95.
        """
        x = np.asarray(x_actor, dtype=np.float32)
        if not self.agents:
            return self._probabilities(x.reshape(1, -1, self.n_inputs)).reshape(x.shape[:-1])
        return self._probabilities(x)

    def _probabilities(self, x: np.ndarray) -> np.ndarray:
        """(A, E, 5) -> (A, E)."""
        quarter = x[..., 4]
        q = quarter.astype(np.int64)
        if ((q != quarter) | (q < 0) | (q >= QUARTERS_PER_DAY)).any():
            raise ValueError(f"t must be a whole quarter of the day 0..95, got {quarter}")
        scaled = (x[..., :2] - self.t_min_c) / (self.t_max_c - self.t_min_c)
        features = np.concatenate([scaled, x[..., 2:4]], axis=-1)
        if self.kind == "fc":
            z = np.concatenate([features, x[..., 4:5] / np.float32(QUARTERS_PER_DAY), x[..., 5:]], axis=-1)
            (w0, b0), (w1, b1), (w2, b2) = self.layers
            z = _relu(z @ w0 + b0)
            z = _relu(z @ w1 + b1)
            return _sigmoid((z @ w2 + b2)[..., 0])
        z = np.concatenate([features, quarter[..., None] / np.float32(QUARTERS_PER_DAY), x[..., 5:]], axis=-1)
        for w, b in self.layers[:2]:
            z = _relu(z @ w + b)  # (A, E, in) @ (A, in, out)
        a = np.arange(x.shape[0])[:, None]
        w, b = self.layers[2]
        z = z[..., None, None, :] @ w[a, q] + b[a, q]  # (A, E, 1, 1, in) @ (A, E, K, in, 1)
        logit = (z[..., 0, 0] * self.mix[q]).sum(axis=-1)
        t_b = x[..., 0]  # the backup neuron, Eq. 10
        forced = np.where(t_b <= self.t_min_c, 1.0, np.where(t_b >= self.t_max_c, 0.0, -1.0))
        return np.where(forced >= 0, forced, _sigmoid(logit))


def _sigmoid(z: np.ndarray) -> np.ndarray:
    """The logistic function, without overflow at large |z| (NaN stays NaN)."""
    return np.float32(0.5) + np.float32(0.5) * np.tanh(np.float32(0.5) * z)


def load_numpy_policy(path: str | Path, agent: int = 0) -> NumpyPolicy:
    """The actor of agent `agent` of a pretrained/final/checkpoint file of ewh_control.learning.train;
    CheckpointError naming the file if it is unusable or its weights do not fit its header."""
    cfg, band, weights, _ = checkpoint_agents(path, agent)
    if cfg.actor == "expert":
        f, h = cfg.expert_feature_width, cfg.expert_hidden_width
        shapes = [(5 + cfg.actor_net_load, f), (f, h), (N_HOURS, h, 1)]
    else:
        h = cfg.fc_actor_hidden
        shapes = [(5 + cfg.actor_net_load, h), (h, h), (h, 1)]
    layers = []
    for i, shape in enumerate(shapes):
        w = weights.get(f"model.actor.layers.{i}.weight")
        b = weights.get(f"model.actor.layers.{i}.bias")
        if w is None or b is None or w.shape[1:] != shape or b.shape[1:] != shape[:-2] + shape[-1:]:
            found = None if w is None or b is None else (w.shape[1:], b.shape[1:])
            raise CheckpointError(f"{path}: weights do not fit the architecture in its header (actor "
                                  f"layer {i}: expected weight {shape}, found {found})")
        layers.append((w[agent], b[agent]))
    return NumpyPolicy(cfg, band, layers)
