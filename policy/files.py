"""Policy files: ONNX only, checked before loading, run with onnxruntime (contract C2).

A policy file is something people exchange (training writes it, evaluation jobs and the
service read it), so it is untrusted input. Formats that run code when loaded (torch.export
`.pt2` and `torch.save` archives, TorchScript, pickle) are refused from their name and first
bytes, before anything is unpickled. An ONNX file is a protobuf: parsing it runs no code, and
onnxruntime executes only the standard operators of its graph. Before a session is created:

- the file's size is bounded (`MAX_POLICY_BYTES`) and it starts like a serialized ModelProto;
- it parses as a protobuf and passes `onnx.checker`;
- no tensor refers to external data (a path the loader would open: refused, never followed);
- operators come from the standard domains (or functions defined in the file);
- metadata `vaic.format` = `vaic-policy/1`, `vaic.num_actions`, `vaic.obs_shapes` (JSON);
- each input is an observation group of the env with its shape (`[N, *obs_shapes[group]]`)
  or a recurrent state `state_in.<name>` with its `state_out.<name>` output of equal shape;
- the output `actions` is `[N, num_actions]`; an optional `object_state` is `[N, k]`.

`load_policy_file(path, obs_shapes, num_actions, device)` returns an `OnnxPolicy`, a callable
`policy(obs) -> actions (N, num_actions)` keeping the recurrent state per env (`reset(env_ids)`
zeroes it). `save_onnx_policy(module, path, ...)` writes one with `torch.onnx.export`.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path

import numpy as np
import torch

from hoidata.atomic import atomic_path
from hoidata.errors import InputError

POLICY_FORMAT = "vaic-policy/1"
"""The `vaic.format` metadata value of a policy file."""
MAX_POLICY_BYTES = 512 * 2**20
"""The largest policy file read (a two-stage student is a few MB)."""
STATE_IN = "state_in."
STATE_OUT = "state_out."
ACTIONS = "actions"
OBJECT_STATE = "object_state"

_ALLOWED_DOMAINS = frozenset({"", "ai.onnx", "ai.onnx.ml"})
_CODE_SUFFIXES = {
    ".pt2": "a torch.export archive (.pt2)",
    ".pt": "a torch.save / TorchScript file (.pt)",
    ".pth": "a torch.save file (.pth)",
    ".jit": "a TorchScript file",
    ".ts": "a TorchScript file",
    ".pkl": "a pickle",
    ".pickle": "a pickle",
    ".zip": "a zip archive",
}
_EXPORT_HINT = (
    "vaic loads policies only as ONNX, which cannot run code when loaded: export the network "
    "with torch.onnx.export (or policy.files.save_onnx_policy; docs/security.md)"
)


def _refuse(path: Path, what: str) -> InputError:
    return InputError(
        f"{what}, a format that can run code when loaded; refused. {_EXPORT_HINT}", path=path
    )


def sniff_code_format(head: bytes) -> str | None:
    """What a file that can run code on load looks like from its first bytes, or None."""
    if head.startswith((b"PK\x03\x04", b"PK\x05\x06", b"PK\x07\x08")):
        return "a zip archive (torch.export .pt2, torch.save or TorchScript)"
    if len(head) >= 2 and head[0] == 0x80 and 2 <= head[1] <= 5:
        return "a pickle (torch.save or pickle.dump)"
    return None


def read_policy_bytes(path: str | Path, max_bytes: int = MAX_POLICY_BYTES) -> bytes:
    """The file's bytes, after the checks that need no parsing: exists, is not a format that
    can run code, is not empty or over `max_bytes`, starts like an ONNX ModelProto."""
    path = Path(path)
    if not path.is_file():
        raise InputError("no such policy file", path=path)
    suffix = path.suffix.lower()
    if suffix in _CODE_SUFFIXES:
        raise _refuse(path, _CODE_SUFFIXES[suffix])
    size = path.stat().st_size
    if size == 0:
        raise InputError("the policy file is empty", path=path)
    if size > max_bytes:
        raise InputError(
            f"the policy file is {size / 2**20:.1f} MiB, over the limit of "
            f"{max_bytes / 2**20:.0f} MiB",
            path=path,
        )
    with open(path, "rb") as fh:
        data = fh.read(max_bytes + 1)
    code = sniff_code_format(data[:8])
    if code is not None:
        raise _refuse(path, f"this is {code}")
    # a serialized ModelProto starts with its ir_version: field 1, varint (tag byte 0x08)
    if data[:1] != b"\x08":
        raise InputError(
            "not an ONNX model (it does not start like a serialized ModelProto)", path=path
        )
    return data


def _graph_tensors(graph) -> Iterator:
    yield from graph.initializer
    for st in graph.sparse_initializer:
        yield st.values
        yield st.indices
    yield from _node_tensors(graph.node)


def _node_tensors(nodes) -> Iterator:
    for node in nodes:
        for a in node.attribute:
            if a.HasField("t"):
                yield a.t
            yield from a.tensors
            if a.HasField("g"):
                yield from _graph_tensors(a.g)
            for g in a.graphs:
                yield from _graph_tensors(g)


def _graph_nodes(graph) -> Iterator:
    for node in graph.node:
        yield node
        for a in node.attribute:
            if a.HasField("g"):
                yield from _graph_nodes(a.g)
            for g in a.graphs:
                yield from _graph_nodes(g)


def _dims(value_info) -> list[int | None]:
    """A value's shape: fixed sizes, None for symbolic ones."""
    shape = value_info.type.tensor_type.shape
    return [d.dim_value if d.HasField("dim_value") else None for d in shape.dim]


def _elem_type(value_info) -> int:
    return value_info.type.tensor_type.elem_type


def parse_policy_model(data: bytes, path: Path):
    """The ModelProto of `data`, after the protobuf parse, `onnx.checker` and the external
    data and operator domain checks."""
    import onnx
    from google.protobuf.message import DecodeError

    model = onnx.ModelProto()
    try:
        model.ParseFromString(data)
    except (DecodeError, ValueError, RuntimeError) as exc:
        raise InputError(f"not an ONNX model (truncated or corrupt): {exc}", path=path) from None
    for t in [
        *_graph_tensors(model.graph),
        *(t for f in model.functions for t in _node_tensors(f.node)),
    ]:
        if t.data_location == onnx.TensorProto.EXTERNAL or len(t.external_data):
            where = next((e.value for e in t.external_data if e.key == "location"), "?")
            raise InputError(
                f"tensor '{t.name}' refers to external data ('{where}'); policy files must "
                "hold all their weights (external data is never opened)",
                path=path,
            )
    if not model.graph.node:
        raise InputError(
            "not an ONNX model (truncated or corrupt): the graph has no nodes", path=path
        )
    try:
        onnx.checker.check_model(model)
    except Exception as exc:  # noqa: BLE001 - onnx raises several types for a bad model
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(
            f"not a valid ONNX model (truncated or corrupt): {first}", path=path
        ) from None
    local = {f.domain for f in model.functions}
    for node in [*_graph_nodes(model.graph), *(n for f in model.functions for n in f.node)]:
        if node.domain not in _ALLOWED_DOMAINS and node.domain not in local:
            raise InputError(
                f"operator '{node.op_type}' of domain '{node.domain}' is not a standard ONNX "
                "operator (custom operator libraries are never loaded)",
                path=path,
            )
    return model


def _metadata(model, path: Path, num_actions: int) -> tuple[dict[str, str], dict[str, tuple]]:
    meta = {p.key: p.value for p in model.metadata_props}
    fmt = meta.get("vaic.format")
    if fmt != POLICY_FORMAT:
        raise InputError(
            f"expected '{POLICY_FORMAT}', got {fmt!r} (write policy files with "
            "policy.files.save_onnx_policy or add the metadata of docs/security.md)",
            path=path,
            field="vaic.format",
        )
    try:
        declared = int(meta.get("vaic.num_actions", ""))
    except ValueError:
        raise InputError(
            f"expected an integer, got {meta.get('vaic.num_actions')!r}",
            path=path,
            field="vaic.num_actions",
        ) from None
    if declared != num_actions:
        raise InputError(
            f"the policy is for {declared} actions, the env has {num_actions}",
            path=path,
            field="vaic.num_actions",
        )
    try:
        raw = json.loads(meta.get("vaic.obs_shapes", ""))
        shapes = {str(k): tuple(int(d) for d in v) for k, v in raw.items()}
    except (ValueError, TypeError, AttributeError):
        raise InputError(
            'expected JSON {group: [dims without batch]}, e.g. {"student": [573]}',
            path=path,
            field="vaic.obs_shapes",
        ) from None
    return meta, shapes


def check_policy_model(
    model, path: Path, obs_shapes: Mapping[str, Sequence[int]], num_actions: int
) -> tuple[list[str], dict[str, tuple[int, ...]], dict[str, str]]:
    """Check the graph against the env (module doc); returns the observation groups it reads
    (input order), its recurrent states {name: dims without batch} and its metadata."""
    import onnx

    env_shapes = {str(k): tuple(int(d) for d in v) for k, v in obs_shapes.items()}
    meta, declared = _metadata(model, path, num_actions)
    init = {t.name for t in model.graph.initializer}
    inputs = [v for v in model.graph.input if v.name not in init]
    outputs = {v.name: v for v in model.graph.output}
    groups, states = [], {}
    for v in inputs:
        dims = _dims(v)
        if _elem_type(v) != onnx.TensorProto.FLOAT:
            raise InputError(f"input '{v.name}' must be float32", path=path)
        if not dims:
            raise InputError(f"input '{v.name}' must have a batch dimension [N, ...]", path=path)
        if v.name.startswith(STATE_IN):
            name = v.name[len(STATE_IN) :]
            out = outputs.get(STATE_OUT + name)
            if out is None:
                raise InputError(
                    f"recurrent input '{v.name}' has no output '{STATE_OUT}{name}'", path=path
                )
            if any(d is None or d <= 0 for d in dims[1:]) or _dims(out)[1:] != dims[1:]:
                raise InputError(
                    f"recurrent state '{name}': '{v.name}' {dims} and '{out.name}' "
                    f"{_dims(out)} must have equal fixed shapes after the batch dimension",
                    path=path,
                )
            states[name] = tuple(dims[1:])
            continue
        if v.name not in env_shapes:
            raise InputError(
                f"input '{v.name}' is not an observation group of the env (groups: "
                f"{', '.join(env_shapes)}) nor a recurrent state '{STATE_IN}<name>'",
                path=path,
            )
        want = env_shapes[v.name]
        if tuple(dims[1:]) != want:
            got = ["N" if d is None else d for d in dims[1:]]
            raise InputError(
                f"input '{v.name}' takes [N, {', '.join(map(str, got))}], the env's "
                f"'{v.name}' observations are [N, {', '.join(map(str, want))}] (export it "
                "for this task configuration)",
                path=path,
            )
        if declared.get(v.name) != want:
            raise InputError(
                f"declares '{v.name}' as {declared.get(v.name)}, the input is {list(want)}",
                path=path,
                field="vaic.obs_shapes",
            )
        groups.append(v.name)
    if not groups:
        raise InputError("the policy reads no observation group", path=path)
    act = outputs.get(ACTIONS)
    if act is None:
        raise InputError(
            f"no output '{ACTIONS}' (outputs: {', '.join(outputs) or 'none'})", path=path
        )
    if (
        _elem_type(act) != onnx.TensorProto.FLOAT
        or len(_dims(act)) != 2
        or _dims(act)[1] != num_actions
    ):
        raise InputError(
            f"output '{ACTIONS}' must be float32 [N, {num_actions}], got {_dims(act)}", path=path
        )
    obj = outputs.get(OBJECT_STATE)
    if obj is not None and len(_dims(obj)) != 2:
        raise InputError(f"output '{OBJECT_STATE}' must be [N, k], got {_dims(obj)}", path=path)
    return groups, states, meta


class OnnxPolicy:
    """A checked policy file run by onnxruntime: `policy(obs) -> actions (N, num_actions)`
    on `device`, with its recurrent state kept per env between calls."""

    def __init__(self, session, path: Path, groups, states, num_actions: int, device, meta):
        self.session = session
        self.path = Path(path)
        self.groups = list(groups)
        """The observation groups fed to the network, input order."""
        self.state_shapes = dict(states)
        """Recurrent states {name: dims without batch}."""
        self.num_actions = int(num_actions)
        self.device = torch.device(device)
        self.metadata = dict(meta)
        """The file's metadata_props."""
        self.kind = meta.get("vaic.kind", "")
        self.object_state_frame = meta.get("vaic.object_state_frame")
        self.output_names = [o.name for o in session.get_outputs()]
        self.last_object_state: torch.Tensor | None = None
        """(N, k) the `object_state` output of the last call (None when the file has none)."""
        self.steps = 0
        self._state: dict[str, np.ndarray] | None = None

    def reset(self, env_ids: torch.Tensor | Sequence[int] | None = None) -> None:
        """Zero the recurrent state of `env_ids` (default: all envs)."""
        if self._state is None:
            return
        if env_ids is None:
            self._state = None
            return
        idx = torch.as_tensor(env_ids).reshape(-1).cpu().numpy()
        for s in self._state.values():
            s[idx] = 0.0

    def __call__(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        feeds: dict[str, np.ndarray] = {}
        n = None
        for g in self.groups:
            if g not in obs.keys():
                raise InputError(
                    f"the policy reads observation group '{g}', which the env does not give "
                    f"(groups: {', '.join(obs.keys())})",
                    path=self.path,
                )
            x = obs[g].detach().to("cpu", torch.float32).contiguous().numpy()
            if n is None:
                n = x.shape[0]
            if x.shape[0] != n:
                raise InputError(
                    f"observation groups of different batch sizes ({g}: {x.shape})", path=self.path
                )
            feeds[g] = x
        if self._state is None or next(iter(self._state.values())).shape[0] != n:
            self._state = {k: np.zeros((n, *s), np.float32) for k, s in self.state_shapes.items()}
        for k, s in self._state.items():
            feeds[STATE_IN + k] = s
        try:
            outs = self.session.run(None, feeds)
        except Exception as exc:  # noqa: BLE001 - onnxruntime's errors are the file's or shapes'
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
            raise InputError(
                f"onnxruntime failed on observations of shapes "
                f"{ {g: tuple(v.shape) for g, v in feeds.items()} }: {type(exc).__name__}: {first}",
                path=self.path,
            ) from None
        res = dict(zip(self.output_names, outs, strict=True))
        actions = np.asarray(res[ACTIONS], dtype=np.float32)
        if actions.shape != (n, self.num_actions):
            raise InputError(
                f"the policy returned actions of shape {actions.shape}, expected ({n}, "
                f"{self.num_actions})",
                path=self.path,
                field=ACTIONS,
            )
        bad = ~np.isfinite(actions).all(axis=1)
        if bad.any():
            raise InputError(
                f"the policy returned non-finite actions (NaN or inf) at step {self.steps} for "
                f"env(s) {np.flatnonzero(bad).tolist()[:10]}",
                path=self.path,
                field=ACTIONS,
            )
        for k in self._state:
            self._state[k] = np.array(res[STATE_OUT + k], dtype=np.float32, copy=True)
        if OBJECT_STATE in res:
            self.last_object_state = torch.from_numpy(np.asarray(res[OBJECT_STATE])).to(self.device)
        self.steps += 1
        return torch.from_numpy(actions).to(self.device)


def load_policy_file(
    path: str | Path,
    obs_shapes: Mapping[str, Sequence[int]],
    num_actions: int,
    device: str | torch.device = "cpu",
    *,
    max_bytes: int = MAX_POLICY_BYTES,
) -> OnnxPolicy:
    """Check the policy file `path` against the env's observation shapes ({group: dims
    without batch}) and action count, then load it with onnxruntime (module doc). Errors
    are `InputError`s naming the file; nothing of a refused file is executed."""
    import onnxruntime as ort

    path = Path(path)
    data = read_policy_bytes(path, max_bytes)
    model = parse_policy_model(data, path)
    groups, states, meta = check_policy_model(model, path, obs_shapes, num_actions)
    options = ort.SessionOptions()
    options.log_severity_level = 3
    options.intra_op_num_threads = 1
    try:
        # from the bytes checked above, never from the path (nothing beside it is opened)
        session = ort.InferenceSession(data, options, providers=["CPUExecutionProvider"])
    except Exception as exc:  # noqa: BLE001 - onnxruntime rejected the graph
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"onnxruntime cannot load the policy: {first}", path=path) from None
    return OnnxPolicy(session, path, groups, states, num_actions, device, meta)


def save_onnx_policy(
    module: torch.nn.Module,
    path: str | Path,
    *,
    obs_shapes: Mapping[str, Sequence[int]],
    num_actions: int,
    state_shapes: Mapping[str, Sequence[int]] | None = None,
    object_state_dim: int | None = None,
    kind: str = "student",
    object_state_frame: str | None = None,
    dynamo: bool = True,
) -> Path:
    """Export `module` as a vaic policy file (atomically). Its forward takes the observation
    groups in `obs_shapes` order, then the recurrent states in `state_shapes` order, each
    (N, ...); it returns actions (N, num_actions), then each state's new value, then
    (with `object_state_dim`) the (N, k) object state."""
    import onnx

    states = dict(state_shapes or {})
    obs = {k: tuple(int(d) for d in v) for k, v in obs_shapes.items()}
    inputs = [*obs, *(STATE_IN + k for k in states)]
    outputs = [ACTIONS, *(STATE_OUT + k for k in states)]
    if object_state_dim is not None:
        outputs.append(OBJECT_STATE)
    example = tuple(torch.zeros(2, *s) for s in [*obs.values(), *map(tuple, states.values())])
    batch = {name: {0: "N"} for name in [*inputs, *outputs]}
    path = Path(path)
    module = module.eval()
    with atomic_path(path, suffix=".onnx") as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        kwargs = (
            {"dynamo": dynamo, "dynamic_axes": batch, "external_data": False}
            if dynamo
            else {
                "dynamo": False,
                "dynamic_axes": batch,
            }
        )
        torch.onnx.export(
            module, example, str(tmp), input_names=inputs, output_names=outputs, **kwargs
        )
        model = onnx.load(str(tmp))
        meta = {
            "vaic.format": POLICY_FORMAT,
            "vaic.num_actions": str(int(num_actions)),
            "vaic.obs_shapes": json.dumps({k: list(v) for k, v in obs.items()}),
            "vaic.kind": kind,
        }
        if object_state_frame is not None:
            meta["vaic.object_state_frame"] = object_state_frame
        del model.metadata_props[:]
        for k, v in meta.items():
            model.metadata_props.add(key=k, value=v)
        onnx.save(model, str(tmp))
    return path
