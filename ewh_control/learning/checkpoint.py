"""Trainer checkpoint files: safetensors weights with a JSON header and a SHA-256 over all tensors.

The one reader of a trainer file (`read_checkpoint`: header, format and checksum, numpy arrays),
for the trainer (resume), the greedy policy (numpy, ewh_control.learning.numpy_policy) and the
online learner. It needs no torch: only the functions that hand out torch tensors or networks
import it, so a greedy agent node never loads it. Every unusable file is a CheckpointError naming it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np
from safetensors import SafetensorError, safe_open
from safetensors.numpy import save

from ewh_control.atomic import write_atomically
from ewh_control.learning.config import PPOConfig
from ewh_sim.comfort import ComfortBand

# /2: the expert actor's layers 1-2 are shared by the hours and take t (issue #15); /1 files had
# hourly layers 1-2 without t and must be retrained.
FORMAT = "ewh_control.train/2"
# The digest names each dtype as torch prints it, as it did when torch wrote and read the files.
_DTYPE_NAMES = {np.dtype(n): f"torch.{n}" for n in (
    "float16", "float32", "float64", "int8", "int16", "int32", "int64", "uint8", "bool")}


class CheckpointError(ValueError):
    """A checkpoint that cannot be used; the message names the file."""


# What every reader takes from the JSON header, checked at load so no reader meets a KeyError.
_HEADER = {"format": str, "sha256": str, "phase": str, "update": int, "steps_done": int,
           "config": dict, "architecture": dict, "band": dict, "run": dict, "agents": list}
PHASES = ("pretrain", "test")


def _digest(arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.require(arrays[name], requirements="C")  # keeps 0-d (ascontiguousarray would not)
        h.update(f"{name}:{_DTYPE_NAMES[a.dtype]}:{a.shape};".encode())
        h.update(a.reshape(-1).view(np.uint8).tobytes())
    return h.hexdigest()


def save_checkpoint(path: Path, tensors: dict, meta: dict) -> None:
    """Write torch `tensors` atomically: a temporary file in the same directory, fsync, os.replace."""
    _save_arrays(path, {k: v.detach().contiguous().numpy() for k, v in tensors.items()}, meta)


def _save_arrays(path: Path, arrays: dict[str, np.ndarray], meta: dict) -> None:
    header = {"ewh_control": json.dumps({**meta, "sha256": _digest(arrays)}, sort_keys=True)}
    write_atomically(path, save(arrays, metadata=header))


def with_config(src: str | Path, dst: str | Path, **changes) -> None:
    """A copy of checkpoint `src` at `dst`, the same weights under a config with `changes` (PPOConfig
    fields that do not shape the weights, e.g. the comfort floor's): to run a trained actor
    behind another floor (bench/floor_variants.py)."""
    arrays, meta = read_checkpoint(Path(src))
    meta.pop("sha256")
    PPOConfig(**{**meta["config"], **changes})  # refuses an unknown field or a bad value
    meta["config"] = {**meta["config"], **changes}
    _save_arrays(Path(dst), arrays, meta)


def read_checkpoint(path: Path) -> tuple[dict[str, np.ndarray], dict]:
    """Arrays and metadata of a checkpoint; CheckpointError naming `path` if it is unusable."""
    try:
        with safe_open(str(path), framework="np") as f:
            header = f.metadata() or {}
            arrays = {k: f.get_tensor(k) for k in f.keys()}
    except (SafetensorError, OSError, RuntimeError, ValueError) as e:
        raise CheckpointError(f"{path}: not a readable safetensors checkpoint ({e})") from None
    try:
        meta = json.loads(header["ewh_control"])
    except (KeyError, json.JSONDecodeError):
        raise CheckpointError(f"{path}: no ewh_control metadata; not a checkpoint of this trainer") from None
    if not isinstance(meta, dict):
        raise CheckpointError(f"{path}: ewh_control metadata is a {type(meta).__name__}, not an object")
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"{path}: format {meta.get('format')!r}, expected {FORMAT!r} (a file "
                              "of an older trainer: retrain it with python -m ewh_control.learning.train)")
    try:
        intact = meta.get("sha256") == _digest(arrays)
    except KeyError as e:
        raise CheckpointError(f"{path}: a tensor of dtype {e} this trainer never writes") from None
    if not intact:
        raise CheckpointError(f"{path}: corrupted (SHA-256 of the tensors does not match its header)")
    _check_header(path, meta)
    return arrays, meta


def _check_header(path: Path, meta: dict) -> None:
    """Every header field a reader uses is there with its type (the checksum covers tensors only)."""
    missing = [k for k in _HEADER if k not in meta]
    if missing:
        raise CheckpointError(f"{path}: incomplete header: no {', '.join(missing)}")
    for key, kind in _HEADER.items():
        if not isinstance(meta[key], kind) or (kind is int and isinstance(meta[key], bool)):
            raise CheckpointError(f"{path}: header field {key} is {meta[key]!r}, expected a "
                                  f"{kind.__name__}")
    if meta["phase"] not in PHASES:
        raise CheckpointError(f"{path}: header phase {meta['phase']!r}, expected one of {PHASES}")
    if meta["update"] < 0:
        raise CheckpointError(f"{path}: header update {meta['update']} is negative")
    if not meta["agents"] or not all(isinstance(a, dict) and isinstance(a.get("seed"), int)
                                     and isinstance(a.get("house"), str) for a in meta["agents"]):
        raise CheckpointError(f"{path}: header agents {meta['agents']!r}, expected a list of "
                              "{seed, house} objects")


def load_checkpoint(path: Path) -> tuple[dict, dict]:
    """read_checkpoint as torch tensors (sharing the arrays' memory), for the trainer."""
    import torch

    arrays, meta = read_checkpoint(path)
    return {k: torch.from_numpy(v) for k, v in arrays.items()}, meta


# --- Using a trained policy -------------------------------------------------------------------

def checkpoint_agents(path: str | Path, agent: int) -> tuple[PPOConfig, ComfortBand, dict, int]:
    """Config, comfort band, `model.*` weights (numpy, all agents) and agent count of a trainer
    file; CheckpointError naming the file if it is unusable or holds no agent `agent`."""
    arrays, meta = read_checkpoint(Path(path))
    cfg, band = header_config(path, meta)
    n_agents = len(meta["agents"])
    if not 0 <= agent < n_agents:
        raise CheckpointError(f"{path}: holds agents 0..{n_agents - 1}, not {agent}")
    weights = {k[len("ppo."):]: v for k, v in arrays.items() if k.startswith("ppo.model.")}
    if not weights:
        raise CheckpointError(f"{path}: no ppo.model.* tensors; not a trainer file with agents")
    return cfg, band, weights, n_agents


def header_config(path: str | Path, meta: dict) -> tuple[PPOConfig, ComfortBand]:
    """The PPOConfig and ComfortBand of a loaded header; the config must state the architecture
    its header names and the band all its limits (a field left out would silently take today's
    default)."""
    fields = {f.name for f in dataclasses.fields(PPOConfig)}
    stated = meta["architecture"]
    absent = sorted(k for k in stated if k not in meta["config"])
    if absent:
        raise CheckpointError(f"{path}: header config lacks the architecture fields {absent}")
    absent = sorted(f.name for f in dataclasses.fields(ComfortBand) if f.name not in meta["band"])
    if absent:
        raise CheckpointError(f"{path}: header band lacks {absent}")
    try:
        cfg = PPOConfig(**{k: v for k, v in meta["config"].items() if k in fields})
        band = ComfortBand(**meta["band"])
    except (TypeError, ValueError) as err:
        raise CheckpointError(f"{path}: header config or band unusable: {err}") from None
    # a file written before an architecture option existed states no value for it: the default
    if any(cfg.architecture().get(k) != v for k, v in stated.items()):
        raise CheckpointError(f"{path}: header architecture {stated} disagrees with its config "
                              f"{cfg.architecture()}")
    return cfg, band


class PolicyController:
    """One trained actor as the trainer's torch network, for a single house: act(x_actor) -> u.

    The reference the agent's numpy policy (ewh_control.learning.numpy_policy) is tested and
    benchmarked against.
    """

    def __init__(self, model, n_agents: int, agent: int, greedy: bool = True):
        self.model, self.n_agents, self.agent, self.greedy = model, n_agents, agent, greedy

    def p_on(self, x_actor: np.ndarray) -> float:
        """P(u=1) for Eq. 16 = (T_b [C], mu [C], F_E, P_PV/F_P, t); the backup neuron included."""
        import torch

        from ewh_control.learning.ppo import p_on

        with torch.no_grad():
            x = torch.as_tensor(np.asarray(x_actor, dtype=np.float32)).view(1, 1, -1)
            x = x.expand(self.n_agents, 1, x.shape[-1])  # the stacked layers run every agent of the file
            logit, forced = self.model.actor(x)
            return float(p_on(logit, forced)[self.agent, 0])

    def act(self, x_actor: np.ndarray) -> int:
        p = self.p_on(x_actor)
        return int(p >= 0.5) if self.greedy else int(np.random.random() < p)


def load_policy(path: str | Path, agent: int = 0, greedy: bool = True) -> PolicyController:
    """The torch actor of agent `agent` from a pretrained/final/checkpoint file of this trainer."""
    import torch

    from ewh_control.learning.ppo import ActorCritic

    cfg, band, weights, n_agents = checkpoint_agents(path, agent)
    model = ActorCritic(cfg, band, list(range(n_agents)))
    try:
        model.load_state_dict({k[len("model."):]: torch.from_numpy(v) for k, v in weights.items()})
    except RuntimeError as e:
        raise CheckpointError(f"{path}: weights do not fit the architecture in its header ({e})") from None
    return PolicyController(model, n_agents, agent, greedy)
