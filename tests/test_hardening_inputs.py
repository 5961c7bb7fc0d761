"""Bad data and bad arguments from issue 15: refused at the edge with the file and field
named, one bad input never ends a batch, nothing allocates what a file merely declares."""

from __future__ import annotations

import io
import json
import math
import pickle
import zipfile
from collections import OrderedDict

import numpy as np
import pytest
import torch
from test_bvh_reader import bvh_text
from test_web import make_motion

from hoidata.errors import ClipError, MotionError
from hoidata.motion import RobotMotion
from hoidata.omomo import check_declared_sizes
from vaic.cli import main


def _rewrite(src, dst, **arrays):
    """`src` motion file with some arrays replaced (written raw, bypassing validation)."""
    with np.load(src, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    data.update(arrays)
    np.savez(dst, **data)
    return dst


@pytest.fixture
def good(tmp_path):
    return make_motion(frames=20).save(tmp_path / "good.npz")


@pytest.mark.parametrize(
    ("arrays", "field", "words"),
    [
        ({"object_pos_w": np.full((20, 3), np.nan)}, "object_pos_w", "expected finite values"),
        ({"object_quat_w": np.zeros((20, 4))}, "object_quat_w", "expected unit quaternions"),
        ({"fps": np.array(1e300)}, "fps", "expected a frame rate in [1, 1000] fps"),
        ({"fps": np.array(1e-300)}, "fps", "expected a frame rate in [1, 1000] fps"),
    ],
)
def test_bad_motions_are_refused_on_load_with_the_field(good, tmp_path, arrays, field, words):
    bad = _rewrite(good, tmp_path / "bad.npz", **arrays)
    with pytest.raises(MotionError) as info:
        RobotMotion.load(bad)
    assert info.value.field == field and words in str(info.value) and str(bad) in str(info.value)


def test_export_and_commands_isolate_a_bad_first_motion(good, tmp_path, capsys):
    # the run: the first motion has fps = 1e-300, the others must still be written
    bad = _rewrite(good, tmp_path / "a_first.npz", fps=np.array(1e-300))
    nan = _rewrite(good, tmp_path / "b_nan.npz", object_pos_w=np.full((20, 3), np.nan))
    out = tmp_path / "exp"
    code = main(["export", str(bad), str(nan), str(good), "--out", str(out)])
    printed = capsys.readouterr().out
    assert code == 1 and "1 exported, 2 failed" in printed
    assert "a_first.npz" in printed and "'fps'" in printed and "'object_pos_w'" in printed
    assert "Traceback" not in printed
    assert sorted(p.name for p in out.iterdir()) == ["good.mjlab.npz"]
    with np.load(out / "good.mjlab.npz") as z:
        assert all(np.isfinite(z[k]).all() for k in z.files if z[k].dtype.kind == "f")
    out = tmp_path / "cmd"
    code = main(["commands", str(bad), str(good), "--out", str(out), "--no-plot", "--no-mcap", "--no-progress"])  # fmt: skip
    printed = capsys.readouterr().out
    assert code == 1 and "1 written, 1 failed" in printed and "'fps'" in printed
    assert (out / "good.commands.npz").is_file()


@pytest.mark.parametrize("fps", ["0", "-1", "1e6", "1e300", "nan"])
@pytest.mark.parametrize("command", ["retarget", "export", "commands"])
def test_fps_arguments_out_of_range_are_clear_errors(good, tmp_path, capsys, command, fps):
    code = main([command, str(good), "--out", str(tmp_path / "o"), "--fps", fps])
    err = capsys.readouterr().err
    assert code == 2 and "--fps: expected a frame rate in [1, 1000] fps" in err, err
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_bvh_frame_time_and_depth(tmp_path, capsys):
    text = bvh_text().replace("Frame Time: 0.0333333", "Frame Time: 1e-300")
    (tmp_path / "fast.bvh").write_text(text)
    assert main(["info", str(tmp_path / "fast.bvh")]) == 2
    err = capsys.readouterr().err
    assert "fast.bvh" in err and "expected a frame time of 0.001 to 1 s" in err
    # a 3000-deep hierarchy: an error naming the limit, not a RecursionError
    depth = 3000
    lines = [
        "HIERARCHY",
        "ROOT j0",
        "{",
        "OFFSET 0 0 0",
        "CHANNELS 3 Xrotation Yrotation Zrotation",
    ]
    for k in range(1, depth):
        lines += [f"JOINT j{k}", "{", "OFFSET 0 1 0", "CHANNELS 3 Xrotation Yrotation Zrotation"]
    lines += ["}"] * depth + [
        "MOTION",
        "Frames: 1",
        "Frame Time: 0.01",
        " ".join(["0"] * 3 * depth),
    ]
    (tmp_path / "deep.bvh").write_text("\n".join(lines) + "\n")
    assert main(["info", str(tmp_path / "deep.bvh")]) == 2
    err = capsys.readouterr().err
    assert "deep.bvh" in err and "more than 256 deep" in err and "Recursion" not in err


def test_absurd_joint_scales_say_what_is_wrong(tmp_path, capsys):
    (tmp_path / "huge.bvh").write_text(bvh_text(scale=1e30))
    assert main(["info", str(tmp_path / "huge.bvh"), "--json"]) == 2
    err = capsys.readouterr().err
    assert "huge.bvh" in err and "1.75e+32 units tall" in err
    # generic positions with every joint at 1e30 (head over feet: "0 units tall" once)
    from hoidata.clip import HOIClip

    with pytest.raises(ClipError, match=r"joint positions reach 1e\+30 m"):
        HOIClip(
            name="far",
            fps=30.0,
            joint_names=("pelvis", "head", "l_ankle", "r_ankle"),
            joint_pos_w=np.full((3, 4, 3), 1e30),
            roles={},
        )


class _Storage:
    """A fake storage whose persistent id declares `numel` floats."""

    def __init__(self, numel):
        self.numel = numel


class _Tensor:
    def __init__(self, numel, size):
        self.storage, self.size = _Storage(numel), size

    def __reduce__(self):
        return (
            torch._utils._rebuild_tensor_v2,
            (self.storage, 0, self.size, (self.size[1], 1), False, OrderedDict()),
        )


class _Pickler(pickle.Pickler):
    def persistent_id(self, obj):
        if isinstance(obj, _Storage):
            return ("storage", torch.FloatStorage, "0", "cpu", obj.numel)
        return None


def _crafted_pt(path, numel, size, held_bytes=64):
    buf = io.BytesIO()
    _Pickler(buf, protocol=2).dump(_Tensor(numel, size))
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as z:
        z.writestr("archive/data.pkl", buf.getvalue())
        z.writestr("archive/byteorder", "little")
        z.writestr("archive/data/0", b"\0" * held_bytes)
        z.writestr("archive/version", "3\n")
    return path


def test_a_pt_declaring_a_huge_tensor_is_refused_before_allocating(tmp_path, capsys):
    size = (10**9, 591)
    evil = _crafted_pt(tmp_path / "sub1_box_001.pt", math.prod(size), size)
    assert evil.stat().st_size < 2000  # 1.6 KB declaring 4.7 TB (float64) / 2.4 TB here
    with pytest.raises(ClipError, match="declares a tensor storage of 2,364,000,000,000 bytes"):
        check_declared_sizes(evil)
    assert main(["info", str(evil)]) == 2
    err = capsys.readouterr().err
    assert "sub1_box_001.pt" in err and "declares a tensor storage" in err
    # a shape larger than its (honest) storage
    liar = _crafted_pt(tmp_path / "liar.pt", 16, (4, 591), held_bytes=64)
    with pytest.raises(ClipError, match=r"declares a tensor of shape \(4, 591\)"):
        check_declared_sizes(liar)
    # the real OMOMO file passes
    from tests.conftest import OMOMO_CLIP

    check_declared_sizes(OMOMO_CLIP)


def test_messages_that_misled(tmp_path, capsys):
    rnd = tmp_path / "random.npz"
    rnd.write_bytes(np.random.default_rng(0).bytes(4096))
    assert main(["info", str(rnd)]) == 2
    err = capsys.readouterr().err
    assert "random.npz" in err and "not an .npz file" in err and "pickled" not in err
    good = make_motion(frames=5).save(tmp_path / "take.npz")
    cut = tmp_path / "cut.npz"
    cut.write_bytes(good.read_bytes()[:300])
    assert main(["info", str(cut)]) == 2
    err = capsys.readouterr().err
    assert "cut.npz" in err and "truncated" in err and "skeleton spec" not in err


def test_rollout_json_has_no_infinity():
    from sim.rollout import _json_safe

    text = json.dumps(
        _json_safe({"envs": [{"reward_sums": {"a": -math.inf, "b": 1.5}, "e": math.nan}]}),
        allow_nan=False,
    )
    assert json.loads(text)["envs"][0] == {"reward_sums": {"a": None, "b": 1.5}, "e": None}
