"""Trainer checkpoint files: safetensors weights with a JSON header and a SHA-256 over all tensors.

The one reader of a trainer file, for the trainer (resume), the greedy policy and the online
learner. Every unusable file is a CheckpointError naming it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np
import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import save

from ewh_control.atomic import write_atomically
from ewh_control.learning.ppo import ActorCritic, PPOConfig, p_on
from ewh_sim.comfort import ComfortBand

FORMAT = "ewh_control.train/1"


class CheckpointError(ValueError):
    """A checkpoint that cannot be used; the message names the file."""



def _digest(tensors: dict[str, torch.Tensor]) -> str:
    h = hashlib.sha256()
    for name in sorted(tensors):
        t = tensors[name].contiguous()
        h.update(f"{name}:{t.dtype}:{tuple(t.shape)};".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def save_checkpoint(path: Path, tensors: dict[str, torch.Tensor], meta: dict) -> None:
    """Write atomically: a temporary file in the same directory, fsync, then os.replace."""
    tensors = {k: v.detach().contiguous().clone() for k, v in tensors.items()}
    header = {"ewh_control": json.dumps({**meta, "sha256": _digest(tensors)}, sort_keys=True)}
    write_atomically(path, save(tensors, metadata=header))


def load_checkpoint(path: Path) -> tuple[dict[str, torch.Tensor], dict]:
    """Tensors and metadata of a checkpoint; CheckpointError naming `path` if it is unusable."""
    try:
        with safe_open(str(path), framework="pt") as f:
            header = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except (SafetensorError, OSError, RuntimeError, ValueError) as e:
        raise CheckpointError(f"{path}: not a readable safetensors checkpoint ({e})") from None
    try:
        meta = json.loads(header["ewh_control"])
    except (KeyError, json.JSONDecodeError):
        raise CheckpointError(f"{path}: no ewh_control metadata; not a checkpoint of this trainer") from None
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"{path}: format {meta.get('format')!r}, expected {FORMAT!r}")
    if meta.get("sha256") != _digest(tensors):
        raise CheckpointError(f"{path}: corrupted (SHA-256 of the tensors does not match its header)")
    return tensors, meta


# --- Using a trained policy -------------------------------------------------------------------

class PolicyController:
    """One trained actor for deployment: act(x_actor) -> u for a single house."""

    def __init__(self, model: ActorCritic, n_agents: int, agent: int, greedy: bool = True):
        self.model, self.n_agents, self.agent, self.greedy = model, n_agents, agent, greedy

    @torch.no_grad()
    def p_on(self, x_actor: np.ndarray) -> float:
        """P(u=1) for Eq. 16 = (T_b [C], mu [C], F_E, P_PV/F_P, t); the backup neuron included."""
        x = torch.as_tensor(np.asarray(x_actor, dtype=np.float32)).view(1, 1, 5)
        x = x.expand(self.n_agents, 1, 5)  # the stacked layers run every agent of the file
        logit, forced = self.model.actor(x)
        return float(p_on(logit, forced)[self.agent, 0])

    def act(self, x_actor: np.ndarray) -> int:
        p = self.p_on(x_actor)
        return int(p >= 0.5) if self.greedy else int(np.random.random() < p)


def checkpoint_agents(path: str | Path, agent: int) -> tuple[PPOConfig, ComfortBand, dict, int]:
    """Config, comfort band, `model.*` weights (all agents) and agent count of a trainer file;
    CheckpointError naming the file if it is unusable or holds no agent `agent`."""
    tensors, meta = load_checkpoint(Path(path))
    fields = {f.name for f in dataclasses.fields(PPOConfig)}
    cfg = PPOConfig(**{k: v for k, v in meta["config"].items() if k in fields})
    n_agents = len(meta["agents"])
    if not 0 <= agent < n_agents:
        raise CheckpointError(f"{path}: holds agents 0..{n_agents - 1}, not {agent}")
    weights = {k[len("ppo."):]: v for k, v in tensors.items() if k.startswith("ppo.model.")}
    return cfg, ComfortBand(**meta["band"]), weights, n_agents


def load_policy(path: str | Path, agent: int = 0, greedy: bool = True) -> PolicyController:
    """The actor of agent `agent` from a pretrained/final/checkpoint file of this trainer."""
    cfg, band, weights, n_agents = checkpoint_agents(path, agent)
    model = ActorCritic(cfg, band, list(range(n_agents)))
    try:
        model.load_state_dict({k[len("model."):]: v for k, v in weights.items()})
    except RuntimeError as e:
        raise CheckpointError(f"{path}: weights do not fit the architecture in its header ({e})") from None
    return PolicyController(model, n_agents, agent, greedy)
