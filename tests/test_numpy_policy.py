"""The agent's numpy policy equals the trainer's torch actor, and the greedy nodes never load torch."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from ewh_control.learning.checkpoint import CheckpointError, load_policy, read_checkpoint
from ewh_control.learning.mdp import quarter_of_day
from ewh_control.learning.numpy_policy import load_numpy_policy
from ewh_control.learning.policy import PAPER_POLICY, SHIPPED_POLICY
from ewh_control.learning.ppo import PPOConfig, p_on
from ewh_control.learning.train import FINAL, RunSpec, train
from ewh_control.simulation.in_process import make_scenario, run_in_process

REPO = Path(__file__).resolve().parents[1]
HEAVY = ("torch", "pandas", "pyarrow", "pvlib", "matplotlib")


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    """(file, agent) of each actor kind: the paper's expert actor and the shipped learner's (net
    load in its input), both shipped, and short trainer runs (4 agents each) of the fully
    connected actor and the expert actor without hour blending."""
    out = {"expert (paper)": (Path(PAPER_POLICY), 0), "shipped": (Path(SHIPPED_POLICY), 0)}
    for label, cfg in (("fc", PPOConfig(actor="fc", pretrain_years=2, rollout_steps=48)),
                       ("expert unblended", PPOConfig(expert_blend_hours=False, pretrain_years=2,
                                                      rollout_steps=48))):
        run_dir = tmp_path_factory.mktemp(label.replace(" ", "_"))
        train(cfg, RunSpec(run_dir=str(run_dir), seeds=(0, 1), test_houses=("house1", "house4"),
                           days=2), progress=False)
        out[label] = (run_dir / FINAL, 3)
    return out


def _torch_p_on(path: Path, agent: int, x: np.ndarray) -> np.ndarray:
    """P(u=1) of the trainer's torch actor for inputs x (B, 5), all at once."""
    policy = load_policy(path, agent=agent)
    xt = torch.as_tensor(x.astype(np.float32)).expand(policy.n_agents, *x.shape)
    with torch.no_grad():
        return p_on(*policy.model.actor(xt))[agent].numpy()


def _random_inputs(n: int, seed: int, n_inputs: int = 5) -> np.ndarray:
    """Eq. 16 inputs around and beyond the comfort band [45, 55] C, every quarter of the day; with
    6 inputs the net load (P_D - P_PV) / 5 kW from -1.6 to 2."""
    rng = np.random.default_rng(seed)
    x = np.column_stack([rng.uniform(40, 60, n), rng.uniform(40, 60, n), rng.uniform(0, 1.5, n),
                         rng.uniform(0, 1.2, n), rng.integers(0, 96, n)]
                        + [rng.uniform(-1.6, 2.0, n)] * (n_inputs == 6))
    x[:8, 0] = [45.0, 55.0, np.nextafter(45.0, 0), np.nextafter(55.0, 99), 45.00001, 54.99999,
                44.999999999, 55.000000001]  # the backup neuron's edges, in float32 as torch sees them
    return x


@pytest.mark.parametrize("kind", ["expert (paper)", "shipped", "fc", "expert unblended"])
def test_numpy_policy_equals_the_torch_actor(checkpoints, kind):
    path, agent = checkpoints[kind]
    x = _random_inputs(20_000, seed=len(kind), n_inputs=load_numpy_policy(path, agent=agent).n_inputs)
    expected = _torch_p_on(path, agent, x)
    got = load_numpy_policy(path, agent=agent).probabilities(x)
    assert np.abs(got - expected).max() <= 2e-6  # float32 rounding of two summation orders
    assert np.array_equal(got >= 0.5, expected >= 0.5)
    torch_policy, numpy_policy = load_policy(path, agent=agent), load_numpy_policy(path, agent=agent)
    for row in x[:300]:  # one input at a time, as the agent asks
        assert abs(numpy_policy.p_on(row) - torch_policy.p_on(row)) <= 1e-6


@pytest.mark.parametrize("kind", ["expert (paper)", "shipped", "fc", "expert unblended"])
def test_one_input_fast_path_is_the_batch_form_bit_for_bit(checkpoints, kind):
    """p_on (the agent's per-step path) gives exactly the float of probabilities() on that one
    input, the backup neuron's float32 edges included."""
    path, agent = checkpoints[kind]
    policy = load_numpy_policy(path, agent=agent)
    for row in _random_inputs(3000, seed=7 + len(kind), n_inputs=policy.n_inputs):
        assert policy.p_on(row) == float(policy.probabilities(row)), row


def test_a_year_of_the_papers_policy_decides_as_torch():
    """The closed loop on house1 for a year with the numpy policy (the paper's expert actor):
    every decision is the one the torch actor takes on the same input."""
    trace = run_in_process(make_scenario("house1", days=365, controller="ppo",
                                         controller_params={"checkpoint": PAPER_POLICY})).trace
    assert len(trace.stamp_s) == 35040 and not trace.fallback.any()
    share = np.divide(trace.pv_w, trace.f_p_w, out=np.zeros_like(trace.pv_w), where=trace.f_p_w > 0)
    x = np.column_stack([trace.t_backup_c, trace.t_mean_c, trace.f_e, share,
                         quarter_of_day(trace.stamp_s)])
    expected = _torch_p_on(Path(PAPER_POLICY), 0, x)
    assert np.abs(load_numpy_policy(PAPER_POLICY).probabilities(x) - expected).max() <= 1e-6
    assert np.array_equal(trace.u_policy, (expected >= 0.5).astype(float))
    assert 0 < trace.u_policy.mean() < 1


def test_numpy_policy_refuses_what_the_torch_reader_refuses(tmp_path):
    data = bytearray(Path(PAPER_POLICY).read_bytes())
    data[-3] ^= 0xFF
    (tmp_path / "flipped.safetensors").write_bytes(bytes(data))
    (tmp_path / "junk.safetensors").write_bytes(b"not a checkpoint")
    for name, message in (("flipped", "corrupted"), ("junk", "not a readable")):
        for loader in (load_numpy_policy, load_policy):
            with pytest.raises(CheckpointError, match=message) as err:
                loader(tmp_path / f"{name}.safetensors")
            assert f"{name}.safetensors" in str(err.value)
    with pytest.raises(CheckpointError, match="holds agents 0..0, not 1"):
        load_numpy_policy(PAPER_POLICY, agent=1)
    with pytest.raises(ValueError, match="whole quarter"):
        load_numpy_policy(PAPER_POLICY).p_on(np.array([50.0, 50.0, 0.5, 0.5, 40.5]))
    arrays, meta = read_checkpoint(Path(PAPER_POLICY))
    assert meta["architecture"]["actor"] == "expert" and arrays["ppo.rng.agent0"].dtype == np.uint8


_NODE_SCRIPT = """
import json, sys
import rclpy
from importlib import import_module
from rclpy.parameter import Parameter
module, cls, params = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
rclpy.init()
node = getattr(import_module(module), cls)(
    parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
if module == "ewh_control.agent.node":
    from ewh_control.control.decision import Observation, decide
    obs = Observation(stamp_s=1656676800.0, t_backup_c=50.0, t_mean_c=50.0, pv_w=500.0,
                      load_w=300.0, u_prev=0, f_e=0.5, f_p_w=2000.0)
    print("decision", decide(node.controller, obs, node.core.band), file=sys.stderr)
node.destroy_node()
rclpy.try_shutdown()
print(json.dumps(sorted(m for m in %r if m in sys.modules)))
""" % (HEAVY,)


def _loaded_in_subprocess(code: str, *args: str) -> list[str]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    out = subprocess.run([sys.executable, "-c", code, *args], cwd=REPO, env=env, check=True,
                         capture_output=True, text=True, timeout=120).stdout
    return json.loads(out.strip().splitlines()[-1])


@pytest.mark.parametrize("module, cls, params, loaded", [
    ("ewh_control.agent.node", "AgentNode", {"controller": "ppo"}, []),
    ("ewh_control.agent.node", "AgentNode", {"controller": "ppo", "learn_online": True}, ["torch"]),
    ("ewh_sim.plant_node", "PlantNode", {}, []),
    ("ewh_sim.playback_node", "PlaybackNode", {"days": 2}, []),
    ("tariff_monitor.monitor_node", "TariffMonitorNode", {}, []),
])
def test_a_node_loads_only_what_it_needs(ros_domain, module, cls, params, loaded):
    """torch only for an agent that learns online; pandas and pyarrow only for a data file."""
    assert _loaded_in_subprocess(_NODE_SCRIPT, module, cls, json.dumps(params)) == loaded


def test_the_launcher_running_the_shipped_policy_loads_no_torch(ros_domain, tmp_path):
    """The launcher with all nodes in its own process (--one-process): a day of the default house,
    the shipped expert actor acting greedily (the default controller)."""
    argv = ["--days", "1", "--one-process", "--no-record", "--json", str(tmp_path / "s.json")]
    code = ("import json, sys\nfrom ewh_control.launch.single import main\n"
            f"assert main({argv!r}) == 0\n"
            f"print(json.dumps(sorted(m for m in {HEAVY!r} if m in sys.modules)))")
    assert _loaded_in_subprocess(code) == []
    assert json.loads((tmp_path / "s.json").read_text())["steps_per_s"] > 0


def test_the_default_is_the_shipped_learner_and_the_papers_actor_when_learning_online():
    """The agent's default checkpoint was trained with learning.config.SHIPPED_LEVERS (net load in
    the actor, comfort floor with its peak trigger), one agent per grid seed; online learning
    starts from the paper's."""
    from ewh_control.learning.config import SHIPPED_LEVERS
    from ewh_control.learning.policy import PPOController

    assert PPOController().checkpoint == SHIPPED_POLICY
    _, meta = read_checkpoint(Path(SHIPPED_POLICY))
    assert {k: meta["config"][k] for k in SHIPPED_LEVERS} == SHIPPED_LEVERS
    policy = load_numpy_policy(SHIPPED_POLICY)
    assert policy.n_inputs == 6 and policy.floor.raise_c == SHIPPED_LEVERS["comfort_floor_raise_c"]
    assert policy.floor.peak_hours == SHIPPED_LEVERS["comfort_floor_peak_hours"]
    assert PPOController(learn_online=True).checkpoint == PAPER_POLICY
