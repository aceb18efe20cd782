"""Online learning (ewh_control.learning.online): the trainer's test phase step by step, in the node and in
process alike, and a learner state on disk that survives restarts and refuses what does not fit."""

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from ewh_control.agent import state_store
from ewh_control.agent.registry import make_controller
from ewh_control.control.decision import Observation, decide
from ewh_control.learning.checkpoint import load_checkpoint
from ewh_control.learning.mdp import reward_kw
from ewh_control.learning.online import OnlineLearner, PeriodPower
from ewh_control.learning.ppo import PPO, PPOConfig
from ewh_control.learning.train import FINAL, PRETRAINED, RunSpec, train
from ewh_control.scoring.summary import Trace
from ewh_control.simulation.in_process import Scenario, make_scenario, run_in_process
from ewh_sim.comfort import ComfortBand
from ewh_sim.datasets import builtin_house
from ewh_sim.plant import Plant

ROOT = Path(__file__).resolve().parents[1]
# 3-day houses: one pre-training "year" of 3 updates, then 2 test-phase updates of 96 steps.
CFG = PPOConfig(pretrain_years=1, test_years=2 / 3, rollout_steps=96)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("online_run")
    train(CFG, RunSpec(run_dir=str(run_dir), seeds=(0,), test_houses=("house1",), days=3),
          progress=False)
    return run_dir


def learning(run_dir: Path, sampling_seed: int = 5) -> dict:
    return {"checkpoint": str(run_dir / PRETRAINED), "learn_online": True,
            "sampling_seed": sampling_seed}


def learner_arrays(arrays: dict, prefix: str = "") -> dict:
    return {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)}


def assert_same_arrays(a: dict, b: dict, only: str = "") -> None:
    keys = sorted(k for k in a if k.startswith(only))
    assert keys and keys == sorted(k for k in b if k.startswith(only))
    for k in keys:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_the_online_learner_is_the_trainers_test_phase(trained):
    """Same seed, house and pre-trained weights: the same u on every step and the same weights and
    Adam moments after the trainer's two updates, bit for bit."""
    final, meta = load_checkpoint(trained / FINAL)
    seed = meta["agents"][0]["sampling_seed"]
    scenario = Scenario(house=builtin_house("house1", days=3), controller="ppo",
                        controller_params=learning(trained, seed))
    result = run_in_process(scenario)
    n = meta["steps_done"]
    assert n == 192 and result.trace.u[:n].sum() > 0
    for name in ("u", "p_ewh_w", "t_backup_c"):
        np.testing.assert_array_equal(getattr(result.trace, name)[:n], final[f"trace.{name}"][0].numpy(),
                                      err_msg=name)
    learner = result.controller._learner
    assert learner.updates == 2 and learner.steps == 288  # step 288 would make the third update
    for key, value in learner.ppo.state_tensors().items():
        if key.startswith(("model.", "adam.")):
            assert torch.equal(value, final[f"ppo.{key}"]), key


def step_inputs(scenario: Scenario, k: int) -> dict:
    """Step k's household record, as run_in_process and the playback node give it."""
    h = scenario.house
    return {"stamp_s": h.stamp_s(k), "pv_w": float(h.pv_w[k]), "load_w": float(h.load_w[k]),
            "draw_l": float(h.draw_l[k]), "f_e": float(scenario.forecast[0][k]),
            "f_p_w": float(scenario.forecast[1][k])}


def test_a_learner_rebuilt_from_its_file_goes_on_as_if_never_stopped(trained, tmp_path):
    """Restarts just before an update is due and between a decision and its step's power."""
    scenario = make_scenario(days=2, controller="ppo", controller_params=learning(trained))
    expected = run_in_process(scenario)
    path = tmp_path / "learner.state"

    def restarted(controller):
        state_store.save(path, controller.state_arrays())
        fresh = make_controller("ppo", **scenario.controller_params)
        fresh.load_state_arrays(state_store.load(path)[0])
        return fresh

    controller = make_controller("ppo", **scenario.controller_params)
    plant, u_prev, u_policy = Plant(scenario.tank, t_init_c=scenario.t_init_c), 0, []
    for k in range(scenario.n_steps):
        inputs = step_inputs(scenario, k)
        if k == 96:
            controller = restarted(controller)
        obs = Observation.from_records(plant.readings(inputs["stamp_s"]), inputs, u_prev)
        decision = decide(controller, obs, scenario.band)
        if k == 130:
            controller = restarted(controller)
        power = plant.step(inputs["stamp_s"], decision.u, inputs["draw_l"])
        controller.observe_power(inputs["stamp_s"], power["p_ewh_w"])
        u_prev = decision.u
        u_policy.append(decision.u_policy)
    np.testing.assert_array_equal(u_policy, expected.trace.u_policy)
    assert controller._learner.updates == 1
    assert_same_arrays(controller.state_arrays(), expected.controller.state_arrays())


def test_ros_loop_with_online_learning_equals_the_in_process_run(ros_domain, ros_run, trained):

    scenario = make_scenario(days=2, first_day=100, controller="ppo",
                             controller_params=learning(trained))
    trace, tariff_last, _ = ros_run(scenario, one_process=True, first_day=100)
    expected = run_in_process(scenario)
    for name in Trace.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(trace, name), getattr(expected.trace, name), err_msg=name)
    assert tariff_last["bill_eur"] == expected.meter.bill().total_eur
    assert expected.controller._learner.updates == 1


# The plant takes a node for gone when DDS drops it from the graph: a SIGKILLed participant after
# its lease (Fast DDS: 20 s), sooner than an agent restarts on a busy machine (its interpreter and
# imports alone took 29 s at load 14, beside two CPU hogs). A lease this long keeps the killed agent on the
# graph until its successor is up, so the plant waits for the restart as for a slow agent.
LONG_LEASE_PARTICIPANT = """  <participant profile_name="long_lease" is_default_profile="true">
    <rtps><builtin><discovery_config>
      <leaseDuration><sec>600</sec></leaseDuration>
    </discovery_config></builtin></rtps>
  </participant>
"""


def long_lease_profiles() -> str:
    """The stack's own Fast DDS profile file (msg_schemas/fastdds.xml) with the long lease added,
    so the test's nodes run the transport the launcher's do."""
    from msg_schemas.rosnode import FASTDDS_PROFILES

    stack = Path(FASTDDS_PROFILES).read_text()
    assert stack.count("</profiles>") == 1, FASTDDS_PROFILES
    return stack.replace("</profiles>", LONG_LEASE_PARTICIPANT + "</profiles>")


def standby_agent(params: dict) -> subprocess.Popen:
    """The agent node's process, its modules imported, that starts the node once it reads a line
    (as launch.start_processes would run it): a restart with its interpreter start-up done, so the
    plant waits seconds for it, not the LONG_WAIT_S after which it publishes the step again."""
    from ewh_control.launch.single import NODES, ros_args
    from msg_schemas.rosnode import LAUNCHER_PID_ENV

    module = NODES["agent"][0]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p),
           LAUNCHER_PID_ENV: str(os.getpid())}
    code = (f"import sys, torch, {module} as node\n"
            "sys.stdin.readline()\n"
            "node.main(sys.argv)")
    return subprocess.Popen([sys.executable, "-c", code, *ros_args(params, "error")], env=env,
                            stdin=subprocess.PIPE, process_group=0)


def test_a_killed_agent_node_resumes_its_learning(ros_domain, dds_shm_cleanup, trained, tmp_path,
                                                  monkeypatch):
    """The agent, its own process, is SIGKILLed after the first update and restarted from its
    state file; the plant waits for it. Every decision on the wire was on disk, and the whole run
    equals an uninterrupted in-process run, trace and learner."""
    import rclpy
    from rclpy.experimental import EventsExecutor

    from ewh_control.launch.collector import Collector
    from ewh_control.launch.single import node_parameters, start_processes, stop_processes
    from msg_schemas.contract import EWH_COMMAND, DecidedBy

    profile = tmp_path / "long_lease.xml"
    profile.write_text(long_lease_profiles())
    monkeypatch.setenv("FASTRTPS_DEFAULT_PROFILES_FILE", str(profile))
    scenario = make_scenario(days=2, controller="ppo", controller_params=learning(trained))
    args = SimpleNamespace(house="default", seed=0, first_day=0.0, days=2.0, step_timeout=0.5)
    params = node_parameters(scenario, args)
    state_file = tmp_path / "agent.state"
    params["agent"]["state_file"] = str(state_file)
    rclpy.init()
    executor = EventsExecutor()
    collector = Collector(scenario.house.start_s, 900.0, scenario.n_steps)
    executor.add_node(collector)
    decided = lambda: len(collector.seen[EWH_COMMAND.topic])  # noqa: E731

    def spin_until(what, predicate, timeout_s):
        deadline = time.monotonic() + timeout_s
        while not predicate():
            assert time.monotonic() < deadline, f"timed out waiting for {what} ({collector.counts()})"
            executor.spin_once(timeout_sec=0.05)

    standby = standby_agent(params["agent"])
    children = start_processes(params, "error")
    try:
        spin_until("120 decisions", lambda: decided() >= 120, 300)  # guards only: hangs
        children["agent"].send_signal(signal.SIGKILL)
        children["agent"].wait(timeout=10)
        killed_at = decided()
        saved = state_store.load(state_file)[0]
        # each command is saved before it is sent: whatever has arrived by now (and whatever is still
        # in flight, checked by the whole run below) was on disk
        assert int(saved["controller/counters"][0]) >= decided() > 96
        assert decided() < scenario.n_steps, "the run ended before the agent was killed"
        children["agent"] = standby
        standby.stdin.write(b"start\n")
        standby.stdin.close()
        spin_until("the whole run", lambda: collector.done, 300)
    finally:
        stop_processes(children if children["agent"] is standby else {**children, "standby": standby})
        executor.remove_node(collector)
        collector.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown()
    expected = run_in_process(scenario)
    # A restart slower than the plant's LONG_WAIT_S (seen with the agent reniced to 19) has the
    # plant publish the one step it waits on again: said in decided_by, every value the same. That
    # step is the first one whose command the collector lacked at the kill, or the one before (a
    # SIGKILL can cut a command's delivery after the collector got it, before the plant did).
    decided_by = collector.trace.decided_by
    asked = np.flatnonzero(decided_by == DecidedBy.ASKED_AGAIN)
    assert len(asked) <= 1 and all(k >= killed_at - 1 for k in asked), (asked, killed_at)
    for name in Trace.__dataclass_fields__:
        actual = getattr(collector.trace, name)
        if name == "decided_by":
            actual = np.where(decided_by == DecidedBy.ASKED_AGAIN, float(DecidedBy.AGENT), decided_by)
        np.testing.assert_array_equal(actual, getattr(expected.trace, name), err_msg=name)
    final = learner_arrays(state_store.load(state_file)[0], "controller/")
    assert_same_arrays(final, expected.controller.state_arrays(), only="ppo.")
    assert int(final["counters"][0]) == scenario.n_steps


def test_wall_clock_learning_takes_the_measured_element_power(ros_domain, trained, tmp_path):
    """The period's mean element power from the bridge's heater records (else relay x rated
    power) is the reward's P_EWH; a restarted node goes on from the saved learner."""
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from ewh_control.agent.node import AgentNode
    from msg_schemas.contract import EWH_COMMAND, EWH_STATE, HOUSEHOLD
    from msg_schemas.convert import to_msg
    from msg_schemas.hardware import HEATER, live
    from msg_schemas.rosnode import record_publisher, record_subscription

    state_file = tmp_path / "agent.state"
    overrides = [Parameter("clock_mode", value="wall"), Parameter("period_s", value=0.5),
                 Parameter("stale_s", value=0.4), Parameter("state_file", value=str(state_file)),
                 Parameter("controller", value="ppo")]
    overrides += [Parameter(k, value=v) for k, v in learning(trained).items()]
    pv_w, load_w = 3000.0, 300.0
    rclpy.init()
    try:
        agent, probe = AgentNode(parameter_overrides=overrides), Node("probe")
        commands = []
        probe.sub = record_subscription(probe, live(EWH_COMMAND), commands.append)
        pubs = [record_publisher(probe, r) for r in (live(EWH_STATE), live(HOUSEHOLD), HEATER)]
        executor = EventsExecutor()
        executor.add_node(agent)
        executor.add_node(probe)

        def run_until(what, predicate, p_ewh_w, guard_s=60.0):
            """Spin, publishing readings every 50 ms, until `predicate()`; the limit only guards
            against a hang."""
            deadline, next_publish = time.monotonic() + guard_s, 0.0
            while not predicate():
                assert time.monotonic() < deadline, f"timed out waiting for {what}"
                executor.spin_once(timeout_sec=0.01)
                if p_ewh_w is None or time.monotonic() < next_publish:
                    continue
                next_publish, now = time.monotonic() + 0.05, time.time()
                for pub, record, values in zip(pubs, (live(EWH_STATE), live(HOUSEHOLD), HEATER), (
                        {"t_top_c": 50.0, "t_bottom_c": 50.0, "t_backup_c": 50.0, "t_mean_c": 50.0},
                        {"pv_w": pv_w, "load_w": load_w, "draw_l": 0.0, "f_e": 1.0, "f_p_w": 4000.0},
                        {"relay_on": 1.0, "p_ewh_w": p_ewh_w, "u": 1.0, "mode": 0.0})):
                    pub.publish(to_msg(record, {"stamp_s": now, **values}))

        learner = agent.controller._learner
        rewarded = lambda: len(learner.builder.reward_kw)  # noqa: E731
        run_until("two rewarded periods", lambda: rewarded() >= 2,
                  p_ewh_w=1234.0)                     # a bridge with a power reading
        measured = rewarded()
        # relay state only: x rated power (2400 W); the period under way at the switch mixes both
        run_until("two more whole periods", lambda: rewarded() >= measured + 3, p_ewh_w=math.nan)
        rewards = [float(r) for r in learner.builder.reward_kw]
        decided = lambda: [c for c in commands if c["fallback"] == 0.0]  # noqa: E731
        run_until("the readings to go stale and every decision to reach the probe", lambda: commands
                  and commands[-1]["fallback"] == 1.0 and len(decided()) == learner.steps, p_ewh_w=None)
        assert measured >= 2 and learner.estimated_rewards == 0 and learner.updates == 0
        assert rewards[:measured] == [np.float32(reward_kw(1234.0, load_w, pv_w))] * measured
        assert rewards[-1] == np.float32(reward_kw(2400.0, load_w, pv_w)) != rewards[0]
        agent.destroy_node()
        again = AgentNode(parameter_overrides=overrides)
        assert again.controller._learner.steps == learner.steps
        assert_same_arrays(again.controller.state_arrays(), learner.state_arrays(), only="ppo.")
        again.destroy_node()
    finally:
        probe.destroy_node()
        rclpy.try_shutdown()


def test_period_power_holds_samples_and_falls_back_to_the_relay():
    power = PeriodPower(hold_s=10.0, keep_s=100.0, rated_power_w=2000.0)
    power.add(0.0, 1000.0, 1.0)
    power.add(5.0, math.nan, 0.0)   # no power reading: the relay is off
    power.add(8.0, math.nan, 1.0)
    assert power.mean_w(0.0, 10.0) == (1000.0 * 5 + 0.0 * 3 + 2000.0 * 2) / 10
    assert math.isnan(power.mean_w(30.0, 40.0))   # nothing held that long


def fc_learner_state() -> dict:
    """The state of a learner with the fully connected actor (another architecture)."""
    cfg = PPOConfig(actor="fc", rollout_steps=96)
    weights = {k: v for k, v in PPO(cfg, ComfortBand(), [0]).state_tensors().items()
               if k.startswith("model.")}
    return OnlineLearner(cfg, ComfortBand(), weights, sampling_seed=1).state_arrays()


def test_a_learner_state_that_does_not_fit_is_refused(trained):
    controller = make_controller("ppo", **learning(trained))
    good = controller.state_arrays()
    with pytest.raises(ValueError, match="another architecture.*'actor': 'fc'"):
        controller.load_state_arrays(fc_learner_state())
    with pytest.raises(ValueError, match="unusable online-learner state"):
        controller.load_state_arrays({k: v for k, v in good.items() if not k.startswith("ppo.rng")})
    with pytest.raises(ValueError, match="no online-learner state"):
        controller.load_state_arrays({"u": np.zeros(1)})
    with pytest.raises(ValueError, match="learn_online is false"):
        make_controller("ppo", checkpoint=learning(trained)["checkpoint"]).load_state_arrays(good)
    assert_same_arrays(controller.state_arrays(), good)  # a refused state changed nothing
    with pytest.raises(ValueError, match="learn_online must be a bool"):
        make_controller("ppo", learn_online="true")
    broken = trained / "broken.safetensors"
    broken.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="parameter checkpoint: .*broken.safetensors"):
        make_controller("ppo", learn_online=True, checkpoint=str(broken))


def test_the_agent_node_names_a_learner_state_file_that_does_not_fit(ros_domain, trained, tmp_path):
    """It stops at start-up with the file and the reason (a damaged file: tests/test_bridge.py)."""
    state_file = tmp_path / "agent.state"
    state_store.save(state_file, {"u_prev": np.array(0, dtype=np.int8),
                                  **{f"controller/{k}": v for k, v in fc_learner_state().items()}},
                     {"controller": "ppo"})
    params = ["controller:=ppo", f"state_file:={state_file}"]
    params += [f"{k}:={str(v).lower() if isinstance(v, bool) else v}" for k, v in learning(trained).items()]
    out = subprocess.run([sys.executable, "-m", "ewh_control.agent.node", "--ros-args",
                          *[a for p in params for a in ("-p", p)]],
                         capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
    assert f"parameter state_file: {state_file}: learner state of another architecture" in out.stderr


def test_the_online_learner_imports_no_rclpy():
    code = "import sys, ewh_control.learning.online; print('rclpy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=ROOT)
    assert out.stdout.strip() == "False"


def test_online_rewards_price_the_grid_offtake_with_the_configs_weight():
    """A checkpoint trained with PPOConfig.reward_grid_weight learns online with the same reward
    (the agent has P_EWH, the load and the PV it needs)."""
    cfg = PPOConfig(rollout_steps=96, reward_grid_weight=0.7)
    weights = {k: v for k, v in PPO(cfg, ComfortBand(), [0]).state_tensors().items() if k.startswith("model.")}
    learner = OnlineLearner(cfg, ComfortBand(), weights, sampling_seed=1)
    stamp = 1654077600.0  # 2022-06-01 12:00 Brussels
    for k, (p_ewh_w, load_w, pv_w) in enumerate([(2400.0, 300.0, 1500.0), (2400.0, 0.0, 0.0)]):
        learner.act(Observation(stamp + 900.0 * k, 50.0, 50.0, pv_w, load_w, 1, 1.0, 4000.0))
        learner.observe_power(stamp + 900.0 * k, p_ewh_w)
    got = [float(r) for r in learner.builder.reward_kw]
    assert got == pytest.approx([1.2 - 0.7 * 1.2, -0.7 * 2.4], abs=1e-6)
