"""Policy files are untrusted: crafted files of every format, none of which may run code.

The formats that can run code on load (a torch.export archive carrying a pickle payload,
TorchScript, a raw pickle) are refused from their name and first bytes, also when renamed
`.onnx`; the payloads are real (unpickling them creates a marker file) and the marker must
not appear. ONNX files are checked before onnxruntime sees them.
"""

from __future__ import annotations

import os
import pickle
import warnings
import zipfile

import numpy as np
import onnx
import pytest
import torch

from hoidata.errors import InputError
from policy.files import load_policy_file, save_onnx_policy

OBS = {"student": (5,), "depth": (1, 4, 4)}
A = 3


class _Payload:
    """Unpickling this creates the file `marker` (what an os.system payload would do)."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.makedirs, (self.marker,))


class TinyRecurrent(torch.nn.Module):
    """student + depth + one recurrent state h -> actions, h', object_state (C2)."""

    def __init__(self):
        super().__init__()
        torch.manual_seed(0)
        self.inp = torch.nn.Linear(5 + 16, 4)
        self.rec = torch.nn.Linear(4, 4)
        self.act = torch.nn.Linear(4, A)
        self.obj = torch.nn.Linear(4, 2)

    def forward(self, student, depth, h):
        x = torch.cat([student, depth.flatten(1)], dim=1)
        h2 = torch.tanh(self.inp(x) + self.rec(h))
        return self.act(h2), h2, self.obj(h2)


@pytest.fixture(scope="module")
def good_onnx(tmp_path_factory):
    path = tmp_path_factory.mktemp("policy") / "tiny.onnx"
    save_onnx_policy(
        TinyRecurrent(),
        path,
        obs_shapes=OBS,
        num_actions=A,
        state_shapes={"h": (4,)},
        object_state_dim=2,
        object_state_frame="pelvis",
        dynamo=False,  # the fast exporter here; the CLI test uses the default (dynamo)
    )
    return path


def _payload_bytes(marker) -> bytes:
    data = pickle.dumps(_Payload(marker), protocol=2)
    return data


def _assert_live(payload: bytes, marker) -> None:
    """The payload is real: unpickling it creates the marker (then it is removed)."""
    pickle.loads(payload)  # noqa: S301 - proving the crafted payload works
    assert os.path.isdir(marker)
    os.rmdir(marker)


def _refused(path, marker, *words) -> str:
    with pytest.raises(InputError) as info:
        load_policy_file(path, OBS, A)
    msg = str(info.value)
    assert str(path) in msg and "ONNX" in msg
    for w in words:
        assert w in msg
    assert not os.path.exists(marker), "the policy file ran code"
    return msg


def test_a_torch_export_archive_with_a_pickle_payload_is_refused_unrun(tmp_path):
    marker = tmp_path / "PWNED"
    payload = _payload_bytes(marker)
    _assert_live(payload, marker)

    class Zero(torch.nn.Module):
        def forward(self, x):
            return x[:, :A] * 0

    real = tmp_path / "real.pt2"
    torch.export.save(torch.export.export(Zero(), (torch.zeros(1, 5),)), str(real))
    evil = tmp_path / "evil.pt2"
    with zipfile.ZipFile(real) as src, zipfile.ZipFile(evil, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            # the weights' storage switched to a pickle carrying the payload
            dst.writestr(item, payload if item.filename.endswith((".pkl", "weight")) else data)
        dst.writestr("real/data/weights/model_weights_config.pkl", payload)
    _refused(evil, marker, "torch.export")
    renamed = tmp_path / "evil.onnx"
    renamed.write_bytes(evil.read_bytes())
    _refused(renamed, marker, "zip archive")


def test_torchscript_and_raw_pickle_are_refused_unrun(tmp_path):
    marker = tmp_path / "PWNED"

    class Zero(torch.nn.Module):
        def forward(self, x):
            return x[:, :A] * 0

    ts = tmp_path / "policy.pt"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.jit.trace(Zero(), torch.zeros(1, 5)).save(str(ts))
    _refused(ts, marker, "TorchScript")
    as_onnx = tmp_path / "scripted.onnx"
    as_onnx.write_bytes(ts.read_bytes())
    _refused(as_onnx, marker, "zip archive")

    payload = _payload_bytes(marker)
    _assert_live(payload, marker)
    for name in ("policy.pkl", "policy.onnx", "policy.bin"):
        p = tmp_path / name
        p.write_bytes(payload)
        _refused(p, marker, "pickle")
    # torch.save's pickle format too
    legacy = tmp_path / "legacy.onnx"
    torch.save(
        {"w": torch.zeros(2), "evil": _Payload(marker)},
        legacy,
        _use_new_zipfile_serialization=False,
    )
    _refused(legacy, marker, "pickle")


def test_a_good_recurrent_onnx_policy_runs_like_its_module(good_onnx):
    policy = load_policy_file(good_onnx, OBS, A)
    assert policy.groups == ["student", "depth"] and policy.state_shapes == {"h": (4,)}
    assert policy.kind == "student" and policy.object_state_frame == "pelvis"
    module = TinyRecurrent().eval()
    gen = torch.Generator().manual_seed(1)
    n = 3
    h = torch.zeros(n, 4)
    for _ in range(4):
        obs = {
            "student": torch.randn(n, 5, generator=gen),
            "depth": torch.rand(n, 1, 4, 4, generator=gen),
            "teacher": torch.randn(n, 7, generator=gen),  # a group it does not read
        }
        actions = policy(obs)
        with torch.no_grad():
            want, h, obj = module(obs["student"], obs["depth"], h)
        torch.testing.assert_close(actions, want, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(policy.last_object_state, obj, atol=1e-5, rtol=1e-5)
    # the state is kept per env: resetting env 1 zeroes only its row
    policy.reset(torch.tensor([1]))
    h[1] = 0
    obs = {"student": torch.ones(n, 5), "depth": torch.zeros(n, 1, 4, 4)}
    with torch.no_grad():
        want = module(obs["student"], obs["depth"], h)[0]
    torch.testing.assert_close(policy(obs), want, atol=1e-5, rtol=1e-5)


def _rename(model, old, new):
    """Rename a graph input or output wherever it is used."""
    for v in [*model.graph.input, *model.graph.output]:
        if v.name == old:
            v.name = new
    for node in model.graph.node:
        for seq in (node.input, node.output):
            for k, name in enumerate(seq):
                if name == old:
                    seq[k] = new


def _edit(src, dst, fn):
    model = onnx.load(str(src))
    fn(model)
    onnx.save(model, str(dst))
    return dst


def test_external_data_pointing_outside_is_refused_never_opened(good_onnx, tmp_path):
    secret = tmp_path.parent / "secret.bin"
    secret.write_bytes(np.zeros(64, np.float32).tobytes())

    def external(model):
        t = model.graph.initializer[0]
        t.ClearField("raw_data")
        del t.float_data[:]
        t.data_location = onnx.TensorProto.EXTERNAL
        for k, v in (("location", "../secret.bin"), ("offset", "0"), ("length", "64")):
            t.external_data.add(key=k, value=v)

    path = _edit(good_onnx, tmp_path / "ext.onnx", external)
    with pytest.raises(InputError, match="external data") as info:
        load_policy_file(path, OBS, A)
    assert str(path) in str(info.value) and "../secret.bin" in str(info.value)


@pytest.mark.parametrize(
    ("edit", "words"),
    [
        (lambda m: _rename(m, "student", "obs"), "input 'obs' is not an observation group"),
        (
            lambda m: m.graph.input[0].type.tensor_type.shape.dim[1].__setattr__("dim_value", 9),
            "input 'student' takes [N, 9], the env's 'student' observations are [N, 5]",
        ),
        (lambda m: _rename(m, "actions", "action"), "no output 'actions'"),
        (lambda m: m.metadata_props[0].__setattr__("value", "other/2"), "field 'vaic.format'"),
        (lambda m: m.metadata_props[1].__setattr__("value", "23"), "for 23 actions, the env has 3"),
    ],
)
def test_wrong_names_widths_and_metadata_are_named(good_onnx, tmp_path, edit, words):
    path = _edit(good_onnx, tmp_path / "bad.onnx", edit)
    with pytest.raises(InputError) as info:
        load_policy_file(path, OBS, A)
    assert str(path) in str(info.value) and words in str(info.value)


def test_wrong_width_against_the_env(good_onnx):
    with pytest.raises(InputError, match=r"observations are \[N, 6\]"):
        load_policy_file(good_onnx, {**OBS, "student": (6,)}, A)


def test_truncated_empty_oversized_and_junk_files(good_onnx, tmp_path):
    data = good_onnx.read_bytes()
    for cut in (len(data) // 2, len(data) - 3, 40):
        p = tmp_path / f"cut{cut}.onnx"
        p.write_bytes(data[:cut])
        with pytest.raises(InputError, match="truncated or corrupt") as info:
            load_policy_file(p, OBS, A)
        assert str(p) in str(info.value)
    empty = tmp_path / "empty.onnx"
    empty.write_bytes(b"")
    with pytest.raises(InputError, match="empty"):
        load_policy_file(empty, OBS, A)
    with pytest.raises(InputError, match="over the limit"):
        load_policy_file(good_onnx, OBS, A, max_bytes=100)
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"\x00junk" * 50)
    with pytest.raises(InputError, match="not an ONNX model"):
        load_policy_file(junk, OBS, A)
    with pytest.raises(InputError, match="no such policy file"):
        load_policy_file(tmp_path / "missing.onnx", OBS, A)


def test_nan_actions_name_the_file(tmp_path):
    class Nan(torch.nn.Module):
        def forward(self, student, depth):
            return student[:, :A] * float("nan")

    path = save_onnx_policy(
        Nan(), tmp_path / "nan.onnx", obs_shapes=OBS, num_actions=A, dynamo=False
    )
    policy = load_policy_file(path, OBS, A)
    with pytest.raises(InputError, match="non-finite actions") as info:
        policy({"student": torch.ones(2, 5), "depth": torch.zeros(2, 1, 4, 4)})
    assert str(path) in str(info.value)
