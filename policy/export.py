"""Export a trained policy as a vaic policy file (ONNX, contract C2) and check it.

The exported graph is written from our own modules (rsl_rl's JIT/ONNX export of a custom
model silently drops what it does not know): the student maps its observation groups and
recurrent state to actions, the new state and its object-state estimate; the teacher maps
its groups to actions. The file carries the C2 metadata and no external data; it is
written atomically. `check_export` runs it with onnxruntime on recorded observations
against the eager model, state carried step by step, and returns the max abs difference.

Student file: inputs `student` [N, D_s], `depth` [N, 1, 36, 64], `state_in.depth_gru`
[N, 64], `state_in.priv_gru` [N, 256]; outputs `actions` [N, 23], `state_out.depth_gru`,
`state_out.priv_gru`, `object_state` [N, k]. Teacher file: inputs `teacher`, `student`;
output `actions`.
"""

from __future__ import annotations

import copy
import dataclasses
import json
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from torch import Tensor, nn

from hoidata.atomic import atomic_path
from hoidata.errors import ConfigError, InputError
from policy.layout import PolicyLayout
from policy.models import StudentPolicy, TeacherActor, _cols
from policy.runner import checkpoints, load_checkpoint

FORMAT = "vaic-policy/1"
STATE_NAMES = ("depth_gru", "priv_gru")
OPSET = 18


class StudentGraph(nn.Module):
    """The student's one-step function for export (a CPU copy in eval mode)."""

    def __init__(self, student: StudentPolicy) -> None:
        super().__init__()
        self.student = copy.deepcopy(student).cpu().eval()

    def forward(self, student: Tensor, depth: Tensor, h_depth: Tensor, h_priv: Tensor):
        mean, s_obj, _, h_d, h_p = self.student.core_step(student, depth, h_depth, h_priv)
        return mean, h_d, h_p, s_obj


class TeacherGraph(nn.Module):
    """The teacher's deterministic action for export (a CPU copy in eval mode)."""

    def __init__(self, teacher: TeacherActor) -> None:
        super().__init__()
        t = copy.deepcopy(teacher).cpu().eval()
        self.normalizer, self.encoder, self.mlp = t.obs_normalizer, t.encoder, t.mlp
        self.teacher_dim, self.prop_ranges = t.teacher_dim, t.prop_ranges

    def forward(self, teacher: Tensor, student: Tensor) -> Tensor:
        x = self.normalizer(torch.cat([teacher, student], -1))
        z = self.encoder(x[..., : self.teacher_dim])
        return self.mlp(torch.cat([z, _cols(x, self.prop_ranges)], -1))


def _io(kind: str, layout: PolicyLayout):
    n = layout.names
    if kind == "student":
        inputs = {
            n.student_group: (layout.student_dim,),
            n.depth_group: tuple(layout.depth_shape),
            "state_in.depth_gru": None,
            "state_in.priv_gru": None,
        }
        outputs = ["actions", "state_out.depth_gru", "state_out.priv_gru", "object_state"]
    else:
        inputs = {n.teacher_group: (layout.teacher_dim,), n.student_group: (layout.student_dim,)}
        outputs = ["actions"]
    return inputs, outputs


def export_onnx(
    model: StudentPolicy | TeacherActor, layout: PolicyLayout, path: Path, num_actions: int
) -> Path:
    """Write `model` (student or teacher) as a C2 policy file at `path` (atomically)."""
    import onnx

    path = Path(path)
    if path.suffix != ".onnx":
        raise ConfigError(
            f"{path}: policy files are ONNX (.onnx); .pt2 / TorchScript / pickle files can run "
            "code when loaded and are not written (contract C2)"
        )
    kind = "student" if isinstance(model, StudentPolicy) else "teacher"
    inputs, outputs = _io(kind, layout)
    if kind == "student":
        graph = StudentGraph(model)
        h_d, h_p = graph.student.zero_state(2, "cpu")
        args = (torch.zeros(2, layout.student_dim), torch.zeros(2, *layout.depth_shape), h_d, h_p)
        shapes = {
            **{k: list(v) for k, v in inputs.items() if v is not None},
            "state_in.depth_gru": [h_d.shape[1]],
            "state_in.priv_gru": [h_p.shape[1]],
        }
    else:
        graph = TeacherGraph(model)
        args = (torch.zeros(2, layout.teacher_dim), torch.zeros(2, layout.student_dim))
        shapes = {k: list(v) for k, v in inputs.items()}
    names_in = list(inputs)
    with atomic_path(path, suffix=".onnx") as tmp:
        with torch.no_grad():
            torch.onnx.export(
                graph,
                args,
                str(tmp),
                input_names=names_in,
                output_names=outputs,
                dynamic_axes={k: {0: "N"} for k in names_in + outputs},
                opset_version=OPSET,
                dynamo=False,
            )
        proto = onnx.load(str(tmp))
        meta = {
            "vaic.format": FORMAT,
            "vaic.num_actions": str(int(num_actions)),
            "vaic.obs_shapes": json.dumps(
                {k: v for k, v in shapes.items() if not k.startswith("state_in.")}
            ),
            "vaic.kind": kind,
        }
        if kind == "student":
            meta["vaic.object_state_frame"] = layout.object_state_frame or "root frame"
        del proto.metadata_props[:]
        for k, v in meta.items():
            entry = proto.metadata_props.add()
            entry.key, entry.value = k, v
        onnx.checker.check_model(proto)
        onnx.save(proto, str(tmp))
    return path


def check_export(
    path: Path,
    model: StudentPolicy | TeacherActor,
    observations: list[TensorDict],
    dones: list[Tensor] | None = None,
) -> float:
    """Max abs difference between the file (onnxruntime) and the eager model over a
    recorded observation sequence (actions, and for the student its object state and its
    recurrent state), the state carried step by step and zeroed after dones."""
    import onnxruntime as ort

    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    names = [i.name for i in sess.get_inputs()]
    worst = 0.0
    model = copy.deepcopy(model).cpu().eval()
    if isinstance(model, StudentPolicy):
        n = observations[0].batch_size[0]
        h = model.zero_state(n, "cpu")
        state = [x.numpy() for x in h]
        g = model.layout.names
        for t, obs in enumerate(observations):
            s, d = obs[g.student_group].float().cpu(), obs[g.depth_group].float().cpu()
            feeds = {
                g.student_group: s.numpy(),
                g.depth_group: d.numpy(),
                "state_in.depth_gru": state[0],
                "state_in.priv_gru": state[1],
            }
            out = sess.run(None, {k: feeds[k] for k in names})
            with torch.no_grad():
                mean, s_obj, _, h_d, h_p = model.core_step(s, d, *h)
            ref = [mean, h_d, h_p, s_obj]
            worst = max(
                worst, *(float(np.abs(o - r.numpy()).max()) for o, r in zip(out, ref, strict=True))
            )
            keep = 1.0 if dones is None else (1.0 - dones[t].float().cpu()).unsqueeze(-1)
            h = (h_d * keep, h_p * keep)
            state = [torch.from_numpy(out[1]) * keep, torch.from_numpy(out[2]) * keep]
            state = [x.numpy().astype(np.float32) for x in state]
        return worst
    graph = TeacherGraph(model)
    tn, sn = model.obs_groups
    for obs in observations:
        feeds = {tn: obs[tn].float().cpu().numpy(), sn: obs[sn].float().cpu().numpy()}
        out = sess.run(None, {k: feeds[k] for k in names})[0]
        with torch.no_grad():
            ref = graph(obs[tn].float().cpu(), obs[sn].float().cpu())
        worst = max(worst, float(np.abs(out - ref.numpy()).max()))
    return worst


# -- from a run folder ------------------------------------------------------------------


def _model_cfg(cfg: dict) -> dict:
    cfg = dict(cfg)
    cfg.pop("class_name")
    return cfg


def _dummy_obs(layout: PolicyLayout) -> TensorDict:
    n = layout.names
    return TensorDict(
        {
            n.teacher_group: torch.zeros(1, layout.teacher_dim),
            n.student_group: torch.zeros(1, layout.student_dim),
            n.depth_group: torch.zeros(1, *layout.depth_shape),
            n.object_state_group: torch.zeros(1, layout.object_state_dim),
        },
        batch_size=[1],
    )


def models_from_checkpoint(data: dict, path: Path) -> dict:
    """{"student": StudentPolicy, "teacher": TeacherActor | None, "layout", "infos"} rebuilt
    from a checkpoint's stored configuration and loaded with its weights."""
    infos = data.get("infos") or {}
    if "runner_cfg" not in infos or "layout" not in infos:
        raise InputError("the checkpoint carries no vaic training configuration", path=path)
    rcfg, layout = infos["runner_cfg"], PolicyLayout.from_dict(infos["layout"])
    stage = int(infos.get("stage", 1))
    num_actions = int(infos.get("num_actions", 23))
    student_cfg = rcfg["student"] if stage == 1 else rcfg["actor"]
    teacher_cfg = rcfg["actor"] if stage == 1 else rcfg["teacher"]
    student = StudentPolicy(num_actions=num_actions, **_model_cfg(student_cfg))
    student.load_state_dict(data["student_state_dict"] if stage == 1 else data["actor_state_dict"])
    n = layout.names
    groups = {"teacher": [n.teacher_group, n.student_group]}
    teacher = TeacherActor(
        _dummy_obs(layout), groups, "teacher", num_actions, **_model_cfg(teacher_cfg)
    )
    teacher.load_state_dict(data["actor_state_dict"] if stage == 1 else data["teacher_state_dict"])
    return {
        "student": student.eval(),
        "teacher": teacher.eval(),
        "layout": layout,
        "infos": infos,
        "stage": stage,
        "num_actions": num_actions,
    }


def latest_checkpoint(run_dir: Path, kind: str) -> Path:
    """The student: the last stage-2 checkpoint, else the last stage-1 one; the teacher:
    the last stage-1 checkpoint."""
    run_dir = Path(run_dir)
    order = ["stage2", "stage1"] if kind == "student" else ["stage1"]
    for stage in order:
        found = checkpoints(run_dir / stage)
        if found:
            return found[-1]
    raise InputError(f"no checkpoint (model_K.pt) under {', '.join(order)}", path=run_dir)


@dataclasses.dataclass
class ExportResult:
    path: Path
    checkpoint: Path
    kind: str
    max_abs_diff: float
    steps_checked: int


def record_observations(
    infos: dict,
    model: StudentPolicy | TeacherActor,
    steps: int,
    num_envs: int,
    motions=None,
    cache_dir=None,
):
    """Observations (and dones) of a short CPU rollout of the stage-2 task (depth rendered)
    driven by the exported model's own deterministic actions."""
    from policy.config import NetworkConfig, PPOConfig, TrainConfig
    from policy.train import build_env

    tc = dict(infos["train_config"])
    tc["ppo"], tc["networks"] = PPOConfig(num_mini_batches=1), NetworkConfig()
    cfg = dataclasses.replace(
        TrainConfig(
            **{
                k: v
                for k, v in tc.items()
                if k in {f.name for f in dataclasses.fields(TrainConfig)}
            }
        ),
        stage=2,
        num_envs=num_envs,
        backend="cpu",
        device="cpu",
        num_threads=1,
    )
    env = build_env(cfg, [Path(m) for m in (motions or infos["motions"])], cache_dir=cache_dir)
    obs_list, dones = [], []
    obs = env.get_observations()
    m = copy.deepcopy(model).cpu().eval()
    if isinstance(m, StudentPolicy):
        m.reset()
    with torch.no_grad():
        for _ in range(steps):
            obs_list.append(obs.clone())
            if isinstance(m, StudentPolicy):
                a = m(obs)
            else:
                a = TeacherGraph(m)(obs[m.obs_groups[0]], obs[m.obs_groups[1]])
            obs, _, done, _ = env.step(a)
            dones.append(done.clone())
            if isinstance(m, StudentPolicy):
                m.reset(done)
    env.close()
    return obs_list, dones


def export_run(
    run_dir: Path,
    out: Path,
    *,
    kind: str = "student",
    checkpoint: Path | None = None,
    steps: int = 50,
    num_envs: int = 2,
    motions=None,
    cache_dir=None,
) -> ExportResult:
    """Export the run's student (or teacher) to `out` and check it on a recorded rollout."""
    if kind not in ("student", "teacher"):
        raise ConfigError(f"kind must be student or teacher, got {kind!r}")
    ckpt = Path(checkpoint) if checkpoint is not None else latest_checkpoint(run_dir, kind)
    built = models_from_checkpoint(load_checkpoint(ckpt, map_location="cpu"), ckpt)
    model = built[kind]
    path = export_onnx(model, built["layout"], Path(out), built["num_actions"])
    obs, dones = record_observations(built["infos"], model, steps, num_envs, motions, cache_dir)
    diff = check_export(path, model, obs, dones)
    return ExportResult(path, ckpt, kind, diff, len(obs))
