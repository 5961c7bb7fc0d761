"""The OMOMO (InterMimic .pt) reader against the real shared clip, and its bad inputs."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import torch

from hoidata.clip import REQUIRED_ROLES
from hoidata.errors import ClipError, MeshError
from hoidata.omomo import SMPLH_JOINT_NAMES, parse_omomo_name, read_omomo
from hoidata.readers import ClipOptions, load_clip
from tests.conftest import OMOMO_CLIP, OMOMO_DIR, OMOMO_MESH


def test_known_values_of_the_shared_clip(omomo_clip):
    clip = omomo_clip
    assert clip.num_frames == 196
    assert clip.fps == 30.0
    assert clip.joint_names[:5] == ("Pelvis", "L_Hip", "L_Knee", "L_Ankle", "L_Toe")
    assert clip.joint_names[13] == "Head" and clip.joint_names[36] == "R_Wrist"
    assert clip.joint_pos_w.shape == (196, 52, 3)
    assert set(REQUIRED_ROLES) <= set(clip.roles)
    assert clip.subject == "sub3"
    assert clip.subject_height_m == pytest.approx(1.9411, abs=1e-4)
    obj = clip.object
    assert obj.name == "largebox"
    np.testing.assert_allclose(obj.pos_w[0], [0.9944, 0.7255, 0.1844], atol=1e-4)
    # File stores xyzw (0.9469, 0.3116, 0.0393, -0.0691); the clip holds wxyz.
    np.testing.assert_allclose(obj.quat_wxyz[0], [-0.0691, 0.9469, 0.3116, 0.0393], atol=1e-4)
    assert obj.mesh_vertices.shape == (13551, 3)
    extent = obj.mesh_vertices.max(0) - obj.mesh_vertices.min(0)
    np.testing.assert_allclose(extent, [0.47, 0.46, 0.41], atol=0.01)
    # The pelvis column block (0:3) agrees with the Pelvis joint.
    raw = torch.load(OMOMO_CLIP, weights_only=True).detach().numpy()
    np.testing.assert_allclose(clip.role_pos_w("pelvis"), raw[:, 0:3], atol=1e-5)


def test_height_estimate_is_close_to_the_recorded_height(omomo_clip):
    assert omomo_clip.estimated_height_m() == pytest.approx(1.94, abs=0.1)


def test_parse_names():
    assert parse_omomo_name("sub3_largebox_003") == ("sub3", "largebox")
    assert parse_omomo_name("sub12_smalltable_010") == ("sub12", "smalltable")
    assert parse_omomo_name("walking") == (None, None)


def _save(tmp_path, name, tensor):
    path = tmp_path / name
    torch.save(tensor, path)
    return path


def _raw():
    return torch.load(OMOMO_CLIP, weights_only=True).detach().clone()


def test_truncated_file(tmp_path):
    data = OMOMO_CLIP.read_bytes()
    path = tmp_path / "sub3_largebox_003.pt"
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ClipError, match=r"sub3_largebox_003\.pt.*truncated"):
        read_omomo(path)


def test_nan_frames_are_named(tmp_path):
    t = _raw()
    t[5, 200] = float("nan")
    t[6, 170] = float("inf")
    path = _save(tmp_path, "sub3_largebox_003.pt", t)
    with pytest.raises(ClipError, match=r"joint_pos_w.*2 frame\(s\).*frames 5, 6"):
        read_omomo(path)


def test_wrong_shape(tmp_path):
    path = _save(tmp_path, "sub3_largebox_003.pt", torch.zeros(10, 500))
    with pytest.raises(ClipError, match=r"expected a tensor of shape \(T, 591\), got \(10, 500\)"):
        read_omomo(path)


def test_single_frame_is_refused(tmp_path):
    path = _save(tmp_path, "sub3_largebox_003.pt", _raw()[:1])
    with pytest.raises(ClipError, match="at least 2 frames"):
        read_omomo(path)


def test_centimetres_are_detected_with_a_fix(tmp_path):
    t = _raw()
    t[:, 0:3] *= 100
    t[:, 162:321] *= 100
    path = _save(tmp_path, "sub3_largebox_003.pt", t)
    with pytest.raises(ClipError, match=r"centimetres.*'cm'"):
        read_omomo(path)


def test_zero_object_quaternion(tmp_path):
    t = _raw()
    t[7, 321:325] = 0
    path = _save(tmp_path, "sub3_largebox_003.pt", t)
    with pytest.raises(ClipError, match=r"objects\[0\]\.quat_wxyz.*frame 7"):
        read_omomo(path)


def test_denormalized_quaternions_warn_and_are_normalized(tmp_path):
    t = _raw()
    t[:, 321:325] *= 1.1
    path = _save(tmp_path, "sub3_largebox_003.pt", t)
    with pytest.warns(UserWarning, match="normalized"):
        clip = read_omomo(path)
    np.testing.assert_allclose(np.linalg.norm(clip.object.quat_wxyz, axis=1), 1.0, atol=1e-9)


class Payload:
    """Unpickling this would run code: the reader must refuse it."""

    def __reduce__(self):
        return (print, ("this must never run",))


def test_pickled_objects_are_never_unpickled(tmp_path, capsys):
    path = tmp_path / "sub3_largebox_003.pt"
    torch.save({"tensor": _raw(), "payload": Payload()}, path)
    with pytest.raises(ClipError, match="refused to load"):
        read_omomo(path)
    assert "this must never run" not in capsys.readouterr().out


def test_missing_mesh_names_the_fix(tmp_path):
    clip_path = tmp_path / "sub3_largebox_003.pt"
    shutil.copy(OMOMO_CLIP, clip_path)
    with pytest.raises(MeshError, match=r"no mesh for object 'largebox'.*--object-mesh"):
        load_clip(clip_path)
    with pytest.raises(MeshError, match=r"no mesh for object 'largebox'.*meshes there: none"):
        load_clip(clip_path, ClipOptions(objects_dir=tmp_path))
    clip = load_clip(clip_path, ClipOptions(objects_dir=OMOMO_DIR))
    assert clip.object.mesh_path.endswith("largebox.obj")
    # No height_dict.pkl beside the copy: the height stays unknown, or comes from the option.
    assert clip.subject_height_m is None
    clip = load_clip(clip_path, ClipOptions(object_mesh=OMOMO_MESH, human_height_m=1.8))
    assert clip.subject_height_m == 1.8


def test_object_name_not_in_file_name(tmp_path):
    path = tmp_path / "take.pt"
    shutil.copy(OMOMO_CLIP, path)
    with pytest.raises(ClipError, match="cannot tell the object from the file name"):
        read_omomo(path)
    assert read_omomo(path, object_name="largebox").object.name == "largebox"


def test_joint_table_matches_the_readme():
    assert len(SMPLH_JOINT_NAMES) == 52
    assert SMPLH_JOINT_NAMES[17] == "L_Wrist" and SMPLH_JOINT_NAMES[-1] == "R_Thumb3"
