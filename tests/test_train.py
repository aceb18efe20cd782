"""Trainer: both phases, checkpoints, resume bit-identical after a stop or a kill, clear errors."""

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from ewh_control.learning.checkpoint import CheckpointError, load_checkpoint, load_policy, save_checkpoint
from ewh_control.learning.ppo import PPOConfig
from ewh_control.learning.train import CHECKPOINT, FINAL, PRETRAINED, RESULTS, RunSpec, train

REPO = Path(__file__).resolve().parents[1]
# Two days of data, 8 pre-training and 4 test updates of 48 steps: a whole run in about a second.
CFG = PPOConfig(pretrain_years=2, rollout_steps=48)
CLI = ["--days", "2", "--seeds", "0", "1", "--test-houses", "house1", "house4",
       "--pretrain-years", "2", "--rollout-steps", "48", "--checkpoint-every", "2", "--no-progress"]


def _run(run_dir, **kwargs) -> RunSpec:
    return RunSpec(run_dir=str(run_dir), seeds=(0, 1), test_houses=("house1", "house4"), days=2,
                   checkpoint_every_updates=2, **kwargs)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted run."""
    run_dir = tmp_path_factory.mktemp("uninterrupted")
    results = train(CFG, _run(run_dir), progress=False)
    return run_dir, results


def _assert_same_run(a: Path, b: Path) -> None:
    for name in (PRETRAINED, FINAL):
        ta, tb = load_file(a / name), load_file(b / name)
        assert ta.keys() == tb.keys()
        for key in ta:
            bits = [t.contiguous().view(-1).view(torch.uint8) for t in (ta[key], tb[key])]
            assert torch.equal(*bits), f"{name}: {key} differs"  # bitwise: NaN outlets match too
    results = [json.loads((d / RESULTS).read_text()) for d in (a, b)]
    cpu = [r.pop("cpu_s") for r in results]   # the finishing invocation's CPU: measured, not simulated
    assert results[0] == results[1] and all(c["finishing_invocation"] > 0 for c in cpu)


def test_a_run_gives_results_for_every_seed_and_house(reference):
    run_dir, results = reference
    assert [(a["seed"], a["house"]) for a in results["agents"]] == [
        (0, "house1"), (0, "house4"), (1, "house1"), (1, "house4")]
    for a in results["agents"]:
        assert a["ppo"]["bill_eur"] > 0 and a["hc"]["bill_eur"] > 0
    assert results["agents"][0]["hc"] == results["agents"][2]["hc"]  # same house, same baseline
    assert results["agents"][0]["ppo"] != results["agents"][2]["ppo"]  # other seed, other agent
    assert sorted(p.name for p in run_dir.iterdir()) == sorted([CHECKPOINT, PRETRAINED, FINAL, RESULTS])


def test_resume_after_stops_is_bit_identical(reference, tmp_path):
    """Stopped after update 3 (between regular checkpoints) and at the phase switch."""
    assert train(CFG, _run(tmp_path), progress=False, stop_after_updates=3) is None
    assert load_checkpoint(tmp_path / CHECKPOINT)[1]["update"] == 3
    assert train(CFG, _run(tmp_path), progress=False, stop_after_updates=6) is None
    assert (tmp_path / PRETRAINED).exists() and not (tmp_path / FINAL).exists()
    train(CFG, _run(tmp_path), progress=False)
    _assert_same_run(reference[0], tmp_path)
    assert json.loads((tmp_path / RESULTS).read_text())["cpu_s"]["resumed"] is True
    assert json.loads((reference[0] / RESULTS).read_text())["cpu_s"]["resumed"] is False


def test_resume_after_kill_is_bit_identical(reference, tmp_path):
    """SIGKILL the command line mid-run, as soon as a checkpoint exists, then resume.

    Whatever the kill interrupts (an update after the checkpoint, or the checkpoint write itself)
    is redone from the last complete checkpoint."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    cmd = [sys.executable, "-m", "ewh_control.learning.train", "--run-dir", str(tmp_path), *CLI]
    proc = subprocess.Popen(cmd, env=env, cwd=REPO, stdout=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while not (tmp_path / CHECKPOINT).exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (tmp_path / FINAL).exists(), "the run ended before it could be killed"
    subprocess.run(cmd, env=env, cwd=REPO, check=True, stdout=subprocess.DEVNULL)
    _assert_same_run(reference[0], tmp_path)


def _corrupt(path: Path, how: str) -> None:
    data = bytearray(path.read_bytes())
    if how == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif how == "flipped":
        data[-3] ^= 0xFF
        path.write_bytes(bytes(data))
    else:
        path.write_bytes(b"not a checkpoint at all")


@pytest.mark.parametrize("how, message", [("truncated", "not a readable safetensors"),
                                          ("flipped", "corrupted"), ("garbage", "not a readable")])
def test_a_damaged_checkpoint_is_refused_naming_the_file(tmp_path, how, message):
    train(CFG, _run(tmp_path), progress=False, stop_after_updates=2)
    _corrupt(tmp_path / CHECKPOINT, how)
    with pytest.raises(CheckpointError, match=message) as err:
        train(CFG, _run(tmp_path), progress=False)
    assert str(tmp_path / CHECKPOINT) in str(err.value)


def test_another_architecture_or_config_is_refused(reference, tmp_path):
    run_dir = reference[0]
    with pytest.raises(CheckpointError, match="wrong architecture") as err:
        train(dataclasses.replace(CFG, actor="fc"), _run(run_dir), progress=False)
    assert str(run_dir / CHECKPOINT) in str(err.value)
    with pytest.raises(CheckpointError, match=r"config values for \['learning_rate'\]"):
        train(dataclasses.replace(CFG, learning_rate=CFG.learning_rate / 2), _run(run_dir), progress=False)
    (tmp_path / "x.safetensors").write_bytes(b"\x00" * 16)
    with pytest.raises(CheckpointError, match="x.safetensors"):
        load_policy(tmp_path / "x.safetensors")


def _rewrite(src: Path, dst: Path, edit=lambda meta: None, drop: str | None = None) -> Path:
    """A copy of a checkpoint with its header edited or a tensor left out, and a valid checksum."""
    tensors, meta = load_checkpoint(src)
    meta = json.loads(json.dumps(meta))
    meta.pop("sha256")
    edit(meta)
    tensors.pop(drop, None)
    save_checkpoint(dst, tensors, meta)
    return dst


def _set(key, value):
    def edit(meta):
        target, _, field = key.rpartition(".")
        (meta[target] if target else meta)[field] = value
    return edit


def _delete(key):
    def edit(meta):
        target, _, field = key.rpartition(".")
        del (meta[target] if target else meta)[field]
    return edit


@pytest.mark.parametrize("edit, message", [
    *[(_delete(k), f"incomplete header: no {k}")
      for k in ("phase", "update", "steps_done", "config", "architecture", "band", "run", "agents")],
    (_set("agents", []), "header agents"), (_set("agents", [{"seed": 0}]), "header agents"),
    (_set("update", "3"), "header field update is '3', expected a int"),
    (_set("config", None), "header field config is None"),
    (_set("phase", "middle"), "header phase 'middle'"),
    (_delete("config.actor"), r"config lacks the architecture fields \['actor'\]"),
    (_delete("band.t_min_c"), r"band lacks \['t_min_c'\]"),
    (_set("band.t_min_c", "warm"), "config or band unusable"),
    (_set("config.critic_hidden", 0), "config or band unusable"),
    (_set("architecture.critic_hidden", 27), "disagrees with its config"),
])
def test_an_incomplete_header_with_a_valid_checksum_is_refused_by_every_reader(reference, tmp_path,
                                                                               edit, message):
    from ewh_control.learning.online import OnlineLearner
    path = _rewrite(reference[0] / FINAL, tmp_path / "edited.safetensors", edit)
    for read in (load_policy, OnlineLearner.from_checkpoint):
        with pytest.raises(CheckpointError, match=message) as err:
            read(path)
        assert str(path) in str(err.value)
    if "config" in message or "band" in message or "architecture" in message:
        return  # the trainer compares config and architecture with its own, tested above
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    _rewrite(reference[0] / CHECKPOINT, run_dir / CHECKPOINT, edit)
    with pytest.raises(CheckpointError, match=message) as err:
        train(CFG, _run(run_dir), progress=False)
    assert str(run_dir / CHECKPOINT) in str(err.value)


@pytest.mark.parametrize("phase, tensor", [("pretrain", "reward_history"), ("pretrain", "ppo.rng.agent1"),
                                           ("pretrain", "env.k"), ("pretrain", "ppo.model.critic.layers.0.bias"),
                                           ("test", "trace.p_ewh_w")])
def test_a_checkpoint_without_a_tensor_it_needs_is_refused(reference, tmp_path, phase, tensor):
    source = tmp_path / "source"
    if phase == "pretrain":
        train(CFG, _run(source), progress=False, stop_after_updates=2)
    else:
        shutil.copytree(reference[0], source)
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    if phase == "test":
        shutil.copy(source / PRETRAINED, run_dir / PRETRAINED)
    assert load_checkpoint(source / CHECKPOINT)[1]["phase"] == phase
    _rewrite(source / CHECKPOINT, run_dir / CHECKPOINT, drop=tensor)
    with pytest.raises(CheckpointError, match=f"no tensor {tensor} for the {phase} phase") as err:
        train(CFG, _run(run_dir), progress=False)
    assert str(run_dir / CHECKPOINT) in str(err.value)


def test_the_grid_refuses_a_final_file_without_its_traces(reference, tmp_path):
    from ewh_control.experiment.grid import Preset, _ppo_runs
    preset = Preset(seeds=(0, 1), houses=("house1", "house4"), pretrain_years=2, days=2)
    shutil.copytree(reference[0], tmp_path / "run")
    assert len(list(_ppo_runs(tmp_path / "run", preset))) == 4
    _rewrite(reference[0] / FINAL, tmp_path / "run" / FINAL, drop="trace.p_ewh_w")
    with pytest.raises(CheckpointError, match="not the final file of a finished run .*no trace.p_ewh_w"):
        list(_ppo_runs(tmp_path / "run", preset))
    shutil.copy(reference[0] / PRETRAINED, tmp_path / "run" / FINAL)
    with pytest.raises(CheckpointError, match=f"{tmp_path / 'run' / FINAL}: .*phase 'pretrain'"):
        list(_ppo_runs(tmp_path / "run", preset))


def test_the_cli_reports_a_bad_checkpoint(tmp_path):
    (tmp_path / CHECKPOINT).write_bytes(b"junk")
    from ewh_control.learning.train import main
    assert main(["--run-dir", str(tmp_path), *CLI]) == 2


def test_a_loaded_policy_obeys_the_backup_and_matches_the_trained_actor(reference):
    run_dir = reference[0]
    policy = load_policy(run_dir / FINAL, agent=3)
    tensors, _ = load_checkpoint(run_dir / FINAL)
    assert torch.equal(policy.model.actor.layers[0].weight,
                       tensors["ppo.model.actor.layers.0.weight"])
    assert policy.act(np.array([44.0, 50.0, 0.5, 0.5, 40])) == 1
    assert policy.act(np.array([55.0, 50.0, 0.5, 0.5, 48])) == 0
    assert 0.0 < policy.p_on(np.array([50.0, 50.0, 0.5, 0.5, 48])) < 1.0


def test_per_update_ppo_statistics_are_kept_and_summarised(reference):
    run_dir, results = reference
    tensors, _ = load_checkpoint(run_dir / FINAL)
    for name in ("approx_kl", "clip_frac", "explained_variance", "policy_loss", "value_loss", "entropy"):
        history = tensors[f"stats.{name}"].numpy()
        assert history.shape == (4, 4) and np.isfinite(history).all(), name   # 4 test updates x 4 agents
        assert results["test_update_stats"][name] == pytest.approx(history.mean(0).tolist())
        assert len(results["pretrain_update_stats_last_year"][name]) == 2     # one per seed
    assert (tensors["stats.clip_frac"].numpy() <= 1).all() and (tensors["stats.approx_kl"].numpy() > -1e-6).all()


def test_greedy_row_is_the_pretrained_actor_as_the_agent_node_runs_it(reference):
    """results.json's ppo_greedy and final.safetensors' greedy.* traces: each test agent's
    pre-trained actor acting greedily without learning, decision for decision what the `ppo`
    controller (numpy, greedy) does with that checkpoint on the same house."""
    from ewh_control.learning.env import EWHVecEnv, run_controllers
    from ewh_control.learning.policy import PPOController
    from ewh_sim.datasets import builtin_house

    run_dir, results = reference
    tensors, meta = load_checkpoint(run_dir / FINAL)
    agents = meta["agents"]
    env = EWHVecEnv([builtin_house(a["house"], days=2) for a in agents])
    n = tensors["greedy.u"].shape[1]
    ctrl = [PPOController(checkpoint=str(run_dir / PRETRAINED), agent=a["pretrained_agent"])
            for a in agents]
    trace = run_controllers(env, ctrl, n)
    np.testing.assert_array_equal(trace["u"], tensors["greedy.u"].numpy())
    np.testing.assert_array_equal(trace["p_ewh_w"], tensors["greedy.p_ewh_w"].numpy())
    for a in results["agents"]:
        assert a["ppo_greedy"]["bill_eur"] > 0 and a["ppo_greedy"] != a["ppo"]


def test_pretraining_keeps_the_expert_hours_one_output_layer_and_the_test_year_parts_them(reference):
    """PPOConfig.expert_pretrain_shared_head: the trainer shares the 24 hourly output layers in
    pre-training only; in the online test year each hour learns its own."""
    run_dir, _ = reference
    assert CFG.actor == "expert" and CFG.expert_pretrain_shared_head
    for name, shared in ((PRETRAINED, True), (FINAL, False)):
        w = load_file(run_dir / name)["ppo.model.actor.layers.2.weight"]  # (agent, hour, in, 1)
        assert torch.equal(w, w[:, :1].expand_as(w)) == shared, name


@pytest.mark.parametrize("floor", [{}, {"comfort_floor_peak_hours": 3},
                                   {"comfort_floor_adapt_step_c": 1.0, "comfort_floor_adapt_start_c": 3.0},
                                   {"comfort_floor_volume_margin_c": 2.0, "comfort_floor_draw_days": 2,
                                    "comfort_floor_peak_hours": 2, "comfort_floor_peak_volume_margin_c": 1.0}])
def test_the_comfort_floor_runs_alike_in_the_trainer_and_the_agent_nodes_controller(tmp_path, floor):
    """A checkpoint trained with the comfort floor, its actor then silenced (asks for heat never,
    so every heating is the floor's or the backup's): the `ppo` controller (numpy, greedy, its own
    draw estimate from the readings) decides as the trainer's greedy run, one for one, and the
    floor heats where the actor alone would not; so with the peak trigger, with the adaptive
    raise (its models of the agent's and HC's tanks run on the readings alike) and with the draw
    volumes' trigger (its model of the tank read now)."""
    from ewh_control.learning.env import EWHVecEnv, run_controllers
    from ewh_control.learning.policy import PPOController
    from ewh_control.learning.train import greedy_traces
    from ewh_sim.comfort import ComfortBand
    from ewh_sim.datasets import builtin_house

    cfg = dataclasses.replace(CFG, comfort_floor_raise_c=8.0, comfort_floor_draw_l=5.0, **floor)
    run = RunSpec(run_dir=str(tmp_path), seeds=(0,), test_houses=("house5",), days=3)
    train(cfg, run, progress=False)
    tensors, meta = load_checkpoint(tmp_path / PRETRAINED)
    tensors["ppo.model.actor.layers.2.bias"] = torch.full_like(tensors["ppo.model.actor.layers.2.bias"], -50.0)
    silenced = tmp_path / "silenced.safetensors"
    save_checkpoint(silenced, tensors, meta)
    weights = {k[4:]: v for k, v in tensors.items() if k.startswith("ppo.model.")}
    agents = [{"seed": 0, "house": "house5", "pretrained_agent": 0, "sampling_seed": 1}]
    n = 3 * 96
    greedy = {r: greedy_traces(dataclasses.replace(cfg, comfort_floor_raise_c=r), run, ComfortBand(),
                               agents, weights, n) for r in (8.0, 0.0)}
    env = EWHVecEnv([builtin_house("house5", days=3)])
    agent = PPOController(checkpoint=str(silenced))
    trace = run_controllers(env, [agent], n)
    np.testing.assert_array_equal(trace["u"], greedy[8.0]["u"])
    if floor.get("comfort_floor_adapt_step_c"):
        assert agent._floor.draw_raise_c[0] != 3.0  # the raise moved: the comparison saw it move
    floor_only = (greedy[8.0]["u"] == 1) & (greedy[0.0]["u"] == 0)
    assert floor_only[:, 96:].sum() >= 4 and not floor_only[:, :96].any()  # from day 2 on


def test_a_checkpoint_written_before_a_config_field_existed_compares_at_its_default():
    """A header without a field added since (here teacher_epochs) is the run of its default: it
    resumes under the default, and is refused under another value, naming the field."""
    from ewh_control.learning.train import _check_compatible

    old = {"architecture": CFG.architecture(),
           "config": {k: v for k, v in dataclasses.asdict(CFG).items() if k != "teacher_epochs"}}
    _check_compatible(Path("old.safetensors"), old, CFG, None)
    with pytest.raises(CheckpointError, match=r"other config values for \['teacher_epochs'\]"):
        _check_compatible(Path("old.safetensors"), old, dataclasses.replace(CFG, teacher_epochs=3), None)
