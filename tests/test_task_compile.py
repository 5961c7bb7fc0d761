"""`TaskConfig.compile`: the compiled task computes what the eager task computes, its
graphs run without guards in or out of inference mode (rsl_rl steps in it), and they are
compiled once per task and machine (`sim.aot`)."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from hoidata.errors import ConfigError
from sim.reference import load_reference
from sim.task import TrackingEnv, training_config

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def cfgs(omomo_retarget, tmp_path_factory):
    path = tmp_path_factory.mktemp("compile") / "sub3_largebox_003.npz"
    omomo_retarget.motion.save(path)
    # the training task: randomized dynamics, pushes, action delay, random starts
    eager = training_config(
        1, (path,), object_kind="box", cache_dir=tmp_path_factory.mktemp("cache")
    )
    return eager, dataclasses.replace(eager, compile=True), load_reference(path)


def _actions(steps: int, n: int) -> torch.Tensor:
    a = torch.randn(steps, n, 23, generator=torch.Generator().manual_seed(7)) * 0.05
    a[4:, 0] *= 40.0  # env 0 falls: its resets run through the graphs too
    return a


def test_compiled_task_matches_the_eager_task(cfgs):
    eager_cfg, compiled_cfg, ref = cfgs
    acts = _actions(16, 3)
    runs = []
    for cfg in (eager_cfg, compiled_cfg):
        env = TrackingEnv(cfg, 3, seed=5, references=[ref])
        seq = [env.get_observations().clone()]
        for a in acts:
            obs, r, d, ex = env.step(a)
            logged = {k: v.clone() for k, v in (ex.get("episode") or ex["log"]).items()}
            seq.append((obs.clone(), r.clone(), d.clone(), ex["time_outs"].clone(), logged))
        env.close()
        runs.append(seq)
    eager, compiled = runs
    assert any(bool(d.any()) for _, _, d, _, _ in eager[1:]), "no env was reset"
    for group in ("teacher", "student", "object_state", "critic"):
        torch.testing.assert_close(compiled[0][group], eager[0][group], atol=1e-4, rtol=1e-4)
    for (oe, re, de, te, le), (oc, rc, dc, tc, lc) in zip(eager[1:], compiled[1:], strict=True):
        assert torch.equal(dc, de) and torch.equal(tc, te)
        torch.testing.assert_close(rc, re, atol=1e-4, rtol=1e-4)
        # rsl_rl's log, and the finished episodes' sums where envs were reset
        assert lc.keys() == le.keys()
        for k in le:
            torch.testing.assert_close(lc[k], le[k], atol=1e-4, rtol=1e-4)
        for group in ("teacher", "student", "object_state"):
            torch.testing.assert_close(oc[group], oe[group], atol=1e-4, rtol=1e-4)


def test_compiled_task_runs_without_dynamo_and_reuses_its_graphs(cfgs):
    """The graphs are compiled ahead of time: no dynamo frame in a step (in or out of
    inference mode, through resets), a second env of the same task loads them from the
    cache, and an input of another shape is a clear error, not a crash."""
    _, compiled_cfg, ref = cfgs
    env = TrackingEnv(compiled_cfg, 3, seed=1, references=[ref])
    acts = _actions(12, 3)
    try:
        counters = torch._dynamo.utils.counters
        counters.clear()
        for k, a in enumerate(acts):
            if k % 2:
                with torch.inference_mode():
                    obs, *_ = env.step(a)
            else:
                obs, *_ = env.step(a)
            if k == 6:
                env.reset(torch.tensor([1]))
        env.reset()
        obs, *_ = env.step(acts[0])
        assert not counters["frames"], dict(counters["frames"])
        assert obs["teacher"].is_inference()
        again = TrackingEnv(compiled_cfg, 3, seed=2, references=[ref])
        try:
            assert set(again.graphs) == {"step", "observe"}
            assert not any(g.compiled for g in again.graphs.values())
            assert {g.path for g in again.graphs.values()} == {g.path for g in env.graphs.values()}
        finally:
            again.close()
        env._air_time = torch.zeros(3, 5)
        with pytest.raises(ConfigError, match=r"task-step: input 4 .*\[3, 5\].*\[3, 2\]"):
            env.step(acts[0])
    finally:
        env.close()
