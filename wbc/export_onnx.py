"""`wbc export`: the deployed single-step policy (`wbc.deploy.DeploymentStep`) as ONNX.

The graph holds the observation mask, the encoder, the command filter and the Transformer core
with its KV cache as explicit inputs and outputs (a ring buffer of `window` frames per layer, see
`wbc.deploy`). The caller feeds the state outputs back as the next step's inputs and sets
``reset`` on the first step of an episode. Metadata (`metadata_props`, JSON values): joint names,
PD gains, default pose, action scale, observation layout, cache shapes, filter radius.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import torch

from wbc.data import DT
from wbc.deploy import INPUT_NAMES, OUTPUT_NAMES, DeploymentStep, deployment_ref_mask
from wbc.layout import PROP, REF_FRAME, Layout

OPSET = 17
INSTALL_HINT = "ONNX export needs onnx and onnxruntime (dependencies of terrainforge): pip install -e ."


class ExportError(RuntimeError):
    """A problem the user can fix (missing dependency, bad checkpoint); no traceback."""


#: the exported names of the observation blocks (a deployment contract: a name changes only
#: with the block's meaning), keyed by their names in ``wbc.layout``
PROP_NAMES = {"projected_gravity": "projected_gravity", "root_ang_vel": "root_angular_velocity",
              "torso_acc": "torso_accelerometer", "joint_pos": "joint_pos_minus_default",
              "joint_vel": "joint_vel"}
REF_FRAME_NAMES = {"joint_pos": "joint_pos_minus_default", "root_rot6d": "root_rotation_6d_rel_robot",
                   "root_step": "root_step_in_prev_ref_root_frame",
                   "root_pos": "root_translation_rel_robot (zeroed in the graph)",
                   "gravity": "gravity_in_ref_root_frame"}


def _ranges(layout: Layout, names: dict) -> list[list]:
    """[[exported name, start, stop], ...] of every block of `layout`, in vector order."""
    return [[names[n], layout[n].start, layout[n].stop] for n in layout.names]


def observation_layout(cfg) -> dict:
    """Names and index ranges of the policy's inputs (docs/wbc-env.md, Observations), read from
    the tables of ``wbc.layout``."""
    return {
        "prop": _ranges(PROP, PROP_NAMES),
        "prev_action": [["previous_action_normalized", 0, cfg.action_dim]],
        "ref_frame": _ranges(REF_FRAME, REF_FRAME_NAMES),
        "ref_frames": cfg.ref_dim // REF_FRAME.size, "ref_frame_dt": DT,
        "joint_order": _joint_names(),
        "action": "target = default_pose + action_scale * action (radians), clipped to the joint range",
    }


def _joint_names() -> list[str]:
    from terrainforge.motion import G1_JOINT_NAMES
    return list(G1_JOINT_NAMES)


def metadata(step: DeploymentStep, env_cfg=None) -> dict[str, str]:
    from wbc.config import EnvConfig
    from wbc.robot_sim import default_joint_pose, pd_gains
    cfg, env_cfg = step.cfg, env_cfg or EnvConfig()
    g = pd_gains()
    hd = cfg.width // cfg.num_heads
    meta = {
        "joint_names": _joint_names(),
        "kp": g["kp"].tolist(), "kd": g["kd"].tolist(), "effort_limit": g["effort"].tolist(),
        "action_scale": g["action_scale"].tolist(),
        "default_pose": default_joint_pose(env_cfg.default_pose).tolist(),
        "control_hz": round(1.0 / DT), "observation_layout": observation_layout(cfg),
        "ref_mask": deployment_ref_mask(cfg.ref_dim // REF_FRAME.size).tolist(),
        "kv_cache_shape": ["layers", "batch", "heads", "window", "head_dim"],
        "layers": cfg.num_layers, "heads": cfg.num_heads, "head_dim": hd, "window": cfg.window,
        "gmm_components": cfg.gmm_components, "latent_dim": cfg.latent_dim,
        "filter_radius": step.radius, "filter_commands": step.filter_commands,
        "inputs": list(INPUT_NAMES), "outputs": list(OUTPUT_NAMES),
    }
    return {k: json.dumps(v) for k, v in meta.items()}


def _require():
    try:
        import onnx  # noqa: F401
        import onnxruntime  # noqa: F401
    except ImportError as error:
        raise ExportError(f"{INSTALL_HINT} ({error})") from error


def export_onnx(step: DeploymentStep, path: str | Path, env_cfg=None) -> Path:
    """Write `step` as ONNX (batch dimension dynamic) with its metadata; returns the path."""
    _require()
    import onnx
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    n = 2
    args = (torch.zeros(n, step.cfg.prop_dim), torch.zeros(n, step.cfg.action_dim),
            torch.zeros(n, step.cfg.ref_dim), torch.ones(n, dtype=torch.bool)) + step.initial_state(n)
    batch_axis = {"k_cache": 1, "v_cache": 1, "k_cache_out": 1, "v_cache_out": 1}
    dynamic = {name: {batch_axis.get(name, 0): "batch"} for name in INPUT_NAMES + OUTPUT_NAMES}
    # The TorchScript exporter: the torch.export-based one needs onnxscript as a further
    # dependency; this graph has no data-dependent control flow, so tracing captures it whole.
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")      # its deprecation note and tracer notes on fixed shapes
        torch.onnx.export(step, args, str(path), input_names=list(INPUT_NAMES),
                          output_names=list(OUTPUT_NAMES), dynamic_axes=dynamic,
                          opset_version=OPSET, dynamo=False)
    proto = onnx.load(str(path))
    for key, value in metadata(step, env_cfg).items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.save(proto, str(path))
    return path


def onnx_session(path: str | Path, threads: int = 1):
    """An onnxruntime CPU session with `threads` intra-op threads (1 = the deployment setting)."""
    _require()
    import onnxruntime as ort
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = max(1, int(threads))
    opts.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


def read_metadata(session) -> dict:
    return {k: json.loads(v) for k, v in session.get_modelmeta().custom_metadata_map.items()}


def initial_state_from_metadata(session):
    """`DeploymentStep.initial_state` rebuilt from an exported model's metadata."""
    meta = read_metadata(session)

    def initial(n: int):
        kv = (meta["layers"], n, meta["heads"], meta["window"], meta["head_dim"])
        k, d = meta["gmm_components"], meta["latent_dim"]
        return (np.zeros(kv, np.float32), np.zeros(kv, np.float32),
                np.full((n, meta["window"]), -1, np.int64), np.zeros(n, np.int64),
                np.zeros((n, k), np.float32), np.zeros((n, k, d), np.float32), np.zeros((n, k, d), np.float32))
    return initial


def export_checkpoint(checkpoint: str | Path, out: str | Path, radius: float = 3.0,
                      filter_commands: bool = True) -> Path:
    """`wbc export`: load a checkpoint, export its deployment step, check it runs in onnxruntime."""
    from wbc.train import TrainError, load_policy
    _require()
    try:
        model = load_policy(checkpoint).model
    except TrainError as error:
        raise ExportError(str(error)) from error
    path = export_onnx(DeploymentStep(model, radius, filter_commands), out)
    onnx_session(path)                        # fail here, not on the robot, if it does not load
    return path
