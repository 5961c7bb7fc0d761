"""Training end to end on the real task (the shared OMOMO clip, CPU backend, a few envs):
two iterations of each stage with finite losses, the log files, checkpoints read with
weights_only, resume, the interrupt checkpoint, the stage-1 -> stage-2 transfer, every env
in the student's mini-batches, depth stored as float16, and the exported ONNX files
against the eager models with onnxruntime."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import pathlib
import signal

import numpy as np
import pytest
import torch

from hoidata.errors import ConfigError, InputError
from policy.config import PPOConfig, TrainConfig
from policy.runner import checkpoints, load_checkpoint
from policy.train import StepTimer, build_env, train

pytestmark = pytest.mark.slow

ENVS = 5  # odd, with 2 mini-batches: rsl_rl's recurrent generator would drop one env


def _cfg(stage: int, **kw) -> TrainConfig:
    ppo = PPOConfig(
        num_steps_per_env=8, num_mini_batches=2, distill_loss_coef=1.0 if stage == 1 else 0.0
    )
    return TrainConfig(
        stage=stage,
        num_envs=ENVS,
        iterations=2,
        save_interval=1,
        backend="cpu",
        device="cpu",
        ppo=ppo,
        **kw,
    )


@pytest.fixture(scope="module")
def motion(omomo_retarget, tmp_path_factory):
    path = tmp_path_factory.mktemp("train") / "sub3_largebox_003.npz"
    omomo_retarget.motion.save(path)
    return path


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("cache")


@pytest.fixture(scope="module")
def stage1_run(motion, cache, tmp_path_factory):
    run = tmp_path_factory.mktemp("run")
    seen = []
    from policy.models import StudentPolicy

    original = StudentPolicy.sequence

    def spy(self, student, depth, dones, state):
        seen.append(student.shape[1])
        return original(self, student, depth, dones, state)

    StudentPolicy.sequence = spy
    try:
        result = train(_cfg(1), [motion], run, cache_dir=cache)
    finally:
        StudentPolicy.sequence = original
    return run, result, seen


def test_stage1_two_iterations(stage1_run):
    run, result, seen = stage1_run
    stage = run / "stage1"
    assert not result.interrupted and result.last_iteration == 1
    rows = [json.loads(line) for line in (stage / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [0, 1]
    for r in rows:
        for key in (
            "env_steps",
            "env_steps_per_s",
            "mean_reward",
            "mean_episode_length",
            "loss_surrogate",
            "loss_value",
            "loss_entropy",
            "loss_object",
            "loss_privileged",
            "loss_distill",
        ):
            assert key in r
        for key, v in r.items():
            if key.startswith("loss_"):
                assert v is not None and math.isfinite(v), (key, v)
    assert rows[-1]["env_steps"] == 2 * ENVS * 8
    assert [p.name for p in checkpoints(stage)] == ["model_0.pt", "model_1.pt"]
    assert list(stage.glob("events.out.tfevents.*"))
    assert (stage / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # every env in the student's mini-batches: 3 epochs x 2 mini-batches per iteration
    assert len(seen) == 2 * 3 * 2
    for k in range(0, len(seen), 2):
        assert seen[k] + seen[k + 1] == ENVS


def test_checkpoint_holds_weights_only(stage1_run, tmp_path):
    run, _, _ = stage1_run
    data = load_checkpoint(run / "stage1" / "model_1.pt")
    assert data["iter"] == 1 and data["infos"]["env_steps"] == 2 * ENVS * 8
    assert {
        "actor_state_dict",
        "critic_state_dict",
        "student_state_dict",
        "optimizer_state_dict",
        "student_optimizer_state_dict",
    } <= set(data)
    # a checkpoint that needs arbitrary unpickling is refused with a clear error
    bad = tmp_path / "model_0.pt"
    torch.save({"actor_state_dict": {}, "iter": 0, "x": pathlib.PurePosixPath("x")}, bad)
    with pytest.raises(InputError, match="weights_only"):
        load_checkpoint(bad)
    with pytest.raises(ConfigError, match="--resume"):
        train(_cfg(1), [], run)


def test_resume_continues_count_optimizer_and_normalizers(stage1_run, motion, cache):
    run, _, _ = stage1_run
    before = load_checkpoint(run / "stage1" / "model_1.pt")
    env = build_env(_cfg(1), [motion], cache_dir=cache)
    from policy.layout import layout_from_env
    from policy.runner import VaicRunner
    from policy.train import runner_config

    layout = layout_from_env(env.get_observations(), env.observation_layout)
    runner = VaicRunner(env, runner_config(_cfg(1), layout), log_dir=None, device="cpu")
    runner.load(str(run / "stage1" / "model_1.pt"))
    assert runner.current_learning_iteration == 2
    norm = runner.alg.actor.obs_normalizer
    torch.testing.assert_close(norm._mean, before["actor_state_dict"]["obs_normalizer._mean"])
    assert int(norm.count) > 0
    saved = before["optimizer_state_dict"]["state"]
    loaded = runner.alg.optimizer.state_dict()["state"]
    torch.testing.assert_close(loaded[0]["exp_avg"], saved[0]["exp_avg"])
    assert runner.alg.learning_rate == pytest.approx(before["learning_rate"])
    result = train(dataclasses.replace(_cfg(1), iterations=1), [motion], run, resume=True, env=env)
    rows = [json.loads(x) for x in (run / "stage1" / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [0, 1, 2]
    assert rows[-1]["env_steps"] == 3 * ENVS * 8
    assert result.checkpoint.name == "model_2.pt"


class _StopAt:
    """The env, raising an interrupt at the k-th step (what Ctrl-C or SIGTERM would do)."""

    def __init__(self, env, k: int, how: str) -> None:
        self.__dict__.update(env=env, k=k, how=how, n=0)

    def step(self, a):
        self.__dict__["n"] += 1
        if self.n == self.k:
            if self.how == "sigterm":
                os.kill(os.getpid(), signal.SIGTERM)
            else:
                raise KeyboardInterrupt
        return self.env.step(a)

    def __getattr__(self, name):
        return getattr(self.env, name)

    def __setattr__(self, name, value):
        setattr(self.env, name, value)


@pytest.mark.parametrize("how", ["sigterm", "ctrl-c"])
def test_interrupt_writes_a_last_checkpoint(how, motion, cache, tmp_path):
    env = build_env(_cfg(1), [motion], cache_dir=cache)
    cfg = dataclasses.replace(_cfg(1), iterations=5, save_interval=100)
    result = train(cfg, [motion], tmp_path, env=_StopAt(env, 8 + 3, how))
    assert result.interrupted
    data = load_checkpoint(result.checkpoint)
    assert data["infos"]["interrupted"] is True
    assert data["iter"] == 0  # iteration 0 was done; 1 was cut short
    assert signal.getsignal(signal.SIGTERM) is not None


@pytest.fixture(scope="module")
def stage2_run(stage1_run, motion, cache):
    run, _, _ = stage1_run
    from policy.algorithms import StudentPPO

    captured = {}
    original = StudentPPO.init_from_stage1

    def spy(self, stage1):
        original(self, stage1)
        captured["student"] = {k: v.clone() for k, v in self.actor.state_dict().items()}
        captured["storage_depth"] = self.storage.observations["depth"].dtype
        captured["stage1"] = stage1

    StudentPPO.init_from_stage1 = spy
    try:
        result = train(_cfg(2), [motion], run, cache_dir=cache)
    finally:
        StudentPPO.init_from_stage1 = original
    return run, result, captured


def test_stage2_starts_from_stage1_and_trains(stage2_run):
    run, result, captured = stage2_run
    stage1 = captured["stage1"]
    for k, v in stage1["student_state_dict"].items():
        if k == "distribution.std_param":
            torch.testing.assert_close(
                captured["student"][k], stage1["actor_state_dict"]["distribution.std_param"]
            )
        else:
            torch.testing.assert_close(captured["student"][k], v)
    assert captured["storage_depth"] == torch.float16
    rows = [json.loads(x) for x in (run / "stage2" / "metrics.jsonl").read_text().splitlines()]
    assert len(rows) == 2
    for r in rows:
        for key in ("loss_surrogate", "loss_value", "loss_object", "loss_privileged"):
            assert math.isfinite(r[key])
    # stage 2 learned: the student's weights moved
    after = load_checkpoint(result.checkpoint)["actor_state_dict"]
    assert any(not torch.equal(after[k], v) for k, v in captured["student"].items())


@pytest.mark.parametrize("kind", ["student", "teacher"])
def test_export_matches_eager(stage2_run, kind, tmp_path, cache):
    import onnx
    import onnxruntime as ort

    from policy.export import export_run

    run, _, _ = stage2_run
    out = tmp_path / f"{kind}.onnx"
    r = export_run(run, out, kind=kind, steps=12, num_envs=2, cache_dir=cache)
    assert r.max_abs_diff < 1e-4
    assert r.checkpoint.parent.name == ("stage2" if kind == "student" else "stage1")
    proto = onnx.load(str(out))
    meta = {p.key: p.value for p in proto.metadata_props}
    assert meta["vaic.format"] == "vaic-policy/1" and meta["vaic.num_actions"] == "23"
    assert meta["vaic.kind"] == kind
    shapes = json.loads(meta["vaic.obs_shapes"])
    sess = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    ins = {i.name: i for i in sess.get_inputs()}
    outs = [o.name for o in sess.get_outputs()]
    if kind == "student":
        assert set(ins) == {"student", "depth", "state_in.depth_gru", "state_in.priv_gru"}
        assert outs == ["actions", "state_out.depth_gru", "state_out.priv_gru", "object_state"]
        assert shapes["depth"] == [1, 36, 64] and "vaic.object_state_frame" in meta
    else:
        assert set(ins) == {"teacher", "student"} and outs == ["actions"]
    # any batch size; outputs as the contract says
    n = 3
    feeds = {}
    for name in ins:
        dims = shapes.get(name) or [64 if "depth" in name else 256]
        feeds[name] = np.zeros((n, *dims), np.float32)
    res = dict(zip(outs, sess.run(None, feeds), strict=True))
    assert res["actions"].shape == (n, 23) and np.isfinite(res["actions"]).all()
    if kind == "student":
        assert res["state_out.depth_gru"].shape == (n, 64)
        assert res["state_out.priv_gru"].shape == (n, 256)
    with pytest.raises(ConfigError, match="ONNX"):
        export_run(run, tmp_path / "p.pt2", kind=kind, steps=1, num_envs=1, cache_dir=cache)


def test_step_timer_counts_the_simulator(motion, cache):
    env = StepTimer(build_env(_cfg(1), [motion], cache_dir=cache))
    env.step(torch.zeros(ENVS, 23))
    assert env.pop() > 0 and env.pop() == 0


def test_each_stage1_loss_decreases_on_a_fixed_rollout(motion, cache):
    from policy.layout import layout_from_env
    from policy.runner import VaicRunner
    from policy.train import runner_config

    torch.manual_seed(0)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as train() runs it: small batches, a shared machine
    cfg = dataclasses.replace(_cfg(1), ppo=dataclasses.replace(_cfg(1).ppo, schedule="fixed"))
    env = build_env(cfg, [motion], cache_dir=cache)
    obs = env.get_observations()
    layout = layout_from_env(obs, env.observation_layout)
    alg = VaicRunner(env, runner_config(cfg, layout), log_dir=None, device="cpu").alg
    with torch.inference_mode():
        for _ in range(cfg.ppo.num_steps_per_env):
            a = alg.act(obs)
            obs, rew, done, extras = env.step(a)
            alg.process_env_step(obs, rew, done, extras)
        alg.compute_returns(obs)
    alg.actor.update_normalization(alg.storage.observations.flatten(0, 1))
    teacher = [alg._teacher_update() for _ in range(4)]
    student = [alg._student_update() for _ in range(4)]
    torch.set_num_threads(threads)
    # the returns are O(100): the critic moves slowly at lr 3e-4, but it moves down
    assert teacher[-1]["value"] < teacher[0]["value"]
    assert teacher[-1]["surrogate"] < teacher[0]["surrogate"]
    for key in ("object", "privileged", "distill"):
        assert student[-1][key] < 0.8 * student[0][key], (key, [s[key] for s in student])
