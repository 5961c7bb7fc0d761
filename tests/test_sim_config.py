"""`vaic sim config --json` against the paper's tables (tab:rewards, tab:domain_rand,
tab:obs_space), as a user runs it."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from tests.conftest import REPO
from tests.test_randomization import PAPER_OBJECTS, PAPER_ROBOT
from tests.test_rewards import PAPER as PAPER_REWARDS

pytestmark = pytest.mark.slow


def _config(*args: str) -> dict:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    out = subprocess.run(
        [sys.executable, "-m", "vaic", "sim", "config", *args, "--json"],
        capture_output=True,
        text=True,
        env=env,
        cwd=REPO,
        timeout=300,
        check=True,
    )
    return json.loads(out.stdout)


@pytest.fixture(scope="module")
def configs():
    return {
        (stage, kind): _config("--stage", str(stage), "--object", kind)
        for stage in (1, 2)
        for kind in ("box", "cart", "skateboard")
    }


def test_rewards_are_the_table(configs):
    for (stage, _), c in configs.items():
        r = c["rewards"]
        assert list(r)[: len(PAPER_REWARDS)] == list(PAPER_REWARDS)
        for term, w in PAPER_REWARDS.items():
            assert r[term]["paper_weight"] == w
            if stage == 2 or "imitation" not in r[term]["section"]:
                assert r[term]["weight"] == w, (stage, term)
            else:  # stage 1: dense tracking, the relaxed priors at full weight
                assert r[term]["weight"] == 1.0, term


def test_randomization_is_the_table_per_object(configs):
    for (_, kind), c in configs.items():
        rand = c["randomization"]
        for row, rng in {**PAPER_ROBOT, **PAPER_OBJECTS[kind]}.items():
            assert rand[row] == list(rng), (kind, row)
        assert rand["push_min_interval_s"] == 2.0
        wheel = {"wheel_mass_kg", "wheel_joint_friction_nm", "wheel_joint_damping"}
        wheel.add("wheel_armature_kg_m2")
        assert set(rand) & wheel == set(PAPER_OBJECTS[kind]) & wheel, kind
        assert c["randomization_settings"]["redraw_per_episode"] is True


def test_observations_layout_and_noise(configs):
    c = configs[1, "box"]
    obs = c["observations"]
    assert set(obs) == {"teacher", "critic", "student", "depth", "object_state"}
    for g, o in obs.items():
        stops = [b for _, b in o["terms"].values()]
        starts = [a for a, _ in o["terms"].values()]
        assert starts[0] == 0 and starts[1:] == stops[:-1] and stops[-1] == o["width"], g
    assert obs["depth"]["shape"] == [1, 36, 64]
    s, t = obs["student"]["noise"], obs["teacher"]["noise"]
    assert s["proprio_history"] == 0.015 and s["base_ang_vel"] == 0.05
    assert t["object_state"] == 0.01 and t["contact_positions"] == 0.01
    assert t["proprio_history"] == 0.0
    assert (
        obs["student"]["terms"]["previous_actions"][1]
        - obs["student"]["terms"]["previous_actions"][0]
        == 3 * 23
    )
    assert c["policy_hz"] == 50.0 and c["depth_zero_fill"] is True
    assert configs[2, "box"]["depth_zero_fill"] is False


def test_the_layout_is_the_envs(configs, omomo_retarget, tmp_path):
    """The printed layout is the one a TrackingEnv exposes (here on the OMOMO box)."""
    from sim.reference import load_reference
    from sim.task import TrackingEnv, training_config

    path = tmp_path / "clip.npz"
    omomo_retarget.motion.save(path)
    cfg = training_config(1, [path], object_kind="mesh", cache_dir=tmp_path / "cache")
    env = TrackingEnv(cfg, 1, references=[load_reference(path)])
    try:
        for g, terms in env.observation_layout.items():
            printed = configs[1, "box"]["observations"][g]["terms"]
            assert {k: [s.start, s.stop] for k, s in terms.items()} == printed, g
    finally:
        env.close()
