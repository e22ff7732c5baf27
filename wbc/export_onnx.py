"""`wbc export`: the deployed single-step policy (`wbc.deploy.DeploymentStep`) as ONNX.

The graph holds the observation mask, the encoder, the command filter and the Transformer core
with its KV cache as explicit inputs and outputs (a ring buffer of `window` frames per layer, see
`wbc.deploy`). The caller feeds the state outputs back as the next step's inputs and sets
``reset`` on the first step of an episode. Metadata (`metadata_props`, JSON values): joint names,
PD gains, default pose, action scale, observation layout, cache shapes, filter radius, model type
and weight format. An MLP checkpoint (`wbc train --model mlp`) exports its
`wbc.mlp_policy.MLPDeploymentStep` the same way: its only state is the episode position.

``weights="int8"`` stores every MatMul/Gemm weight as int8 (onnxruntime dynamic quantization:
per-tensor weight scales, activations quantized per step to uint8 inside the graph), a quarter of
the bytes a batch-1 step reads; see `quantize_weights` and docs/wbc-eval.md for its accuracy.
"""

from __future__ import annotations

import json
import tempfile
import warnings
from pathlib import Path

import numpy as np
import torch

from wbc.data import DT
from wbc.deploy import STATE_NAMES, DeploymentStep, deployment_ref_mask, io_names
from wbc.layout import PROP, REF_FRAME, Layout

OPSET = 17
#: `wbc export --weights` choices
WEIGHT_FORMATS = ("float32", "int8")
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


def metadata(step, env_cfg=None, weights: str = "float32") -> dict[str, str]:
    """The export's metadata for `step` (`DeploymentStep` or `MLPDeploymentStep`), JSON values."""
    from wbc.config import EnvConfig
    from wbc.robot_sim import default_joint_pose, pd_gains
    cfg, env_cfg = step.cfg, env_cfg or EnvConfig()
    g = pd_gains()
    names = tuple(getattr(step, "state_names", STATE_NAMES))
    inputs, outputs = io_names(names)
    meta = {
        "joint_names": _joint_names(),
        "kp": g["kp"].tolist(), "kd": g["kd"].tolist(), "effort_limit": g["effort"].tolist(),
        "action_scale": g["action_scale"].tolist(),
        "default_pose": default_joint_pose(env_cfg.default_pose).tolist(),
        "control_hz": round(1.0 / DT), "observation_layout": observation_layout(cfg),
        "ref_mask": deployment_ref_mask(cfg.ref_dim // REF_FRAME.size).tolist(),
        "model_type": "bwm" if names == STATE_NAMES else "mlp", "weights": weights,
        "state_names": list(names), "inputs": list(inputs), "outputs": list(outputs),
    }
    if names == STATE_NAMES:
        meta.update({
            "kv_cache_shape": ["layers", "batch", "heads", "window", "head_dim"],
            "layers": cfg.num_layers, "heads": cfg.num_heads, "head_dim": cfg.width // cfg.num_heads,
            "window": cfg.window, "gmm_components": cfg.gmm_components, "latent_dim": cfg.latent_dim,
            "filter_radius": step.radius, "filter_commands": step.filter_commands})
    return {k: json.dumps(v) for k, v in meta.items()}


def _require():
    try:
        import onnx  # noqa: F401
        import onnxruntime  # noqa: F401
    except ImportError as error:
        raise ExportError(f"{INSTALL_HINT} ({error})") from error


def export_onnx(step, path: str | Path, env_cfg=None, weights: str = "float32") -> Path:
    """Write `step` (`DeploymentStep` or `MLPDeploymentStep`) as ONNX (batch dimension dynamic)
    with its metadata, its weights as `weights` (`WEIGHT_FORMATS`); returns the path."""
    if weights not in WEIGHT_FORMATS:
        raise ExportError(f"weights must be one of {', '.join(WEIGHT_FORMATS)}, not {weights!r}")
    _require()
    import onnx
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    n = 2
    inputs, outputs = io_names(getattr(step, "state_names", STATE_NAMES))
    args = (torch.zeros(n, step.cfg.prop_dim), torch.zeros(n, step.cfg.action_dim),
            torch.zeros(n, step.cfg.ref_dim), torch.ones(n, dtype=torch.bool)) + tuple(step.initial_state(n))
    batch_axis = {"k_cache": 1, "v_cache": 1, "k_cache_out": 1, "v_cache_out": 1}
    dynamic = {name: {batch_axis.get(name, 0): "batch"} for name in inputs + outputs}
    with tempfile.TemporaryDirectory() as tmp:
        graph = Path(tmp) / "float32.onnx"
        # The TorchScript exporter: the torch.export-based one needs onnxscript as a further
        # dependency; this graph has no data-dependent control flow, so tracing captures it whole.
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore")      # its deprecation note and tracer notes on fixed shapes
            torch.onnx.export(step, args, str(graph), input_names=list(inputs),
                              output_names=list(outputs), dynamic_axes=dynamic,
                              opset_version=OPSET, dynamo=False)
        if weights == "int8":
            quantize_weights(graph, Path(tmp) / "int8.onnx")
            graph = Path(tmp) / "int8.onnx"
        proto = onnx.load(str(graph))
    # only our keys: the quantizer's own (onnx.infer, onnx.quantize) are not JSON
    del proto.metadata_props[:]
    for key, value in metadata(step, env_cfg, weights).items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.save(proto, str(path))
    return path


def quantize_weights(src: Path, dst: Path) -> None:
    """int8 MatMul/Gemm weights by onnxruntime's dynamic quantization (`MatMulInteger` with the
    activation quantized to uint8 per tensor and step, `DynamicQuantizeLinear`).

    Weights use 7 of their 8 bits (``reduce_range``): x86 CPUs without VNNI (AVX2, e.g. this
    project's test machine) multiply uint8 activations by int8 weights with an instruction that
    adds each pair of products into an int16 with saturation; 255 * 127 * 2 overflows it and
    the actions then differ from float32's by as much as the actions themselves, while
    255 * 63 * 2 = 32130 fits. The export cannot know the robot computer's CPU, so it always
    takes the range that is exact on both kinds of CPU."""
    import logging

    import onnx
    from onnxruntime.quantization import QuantType, quantize_dynamic
    model = onnx.load(str(src))
    for k, node in enumerate(model.graph.node):
        node.name = node.name or f"node_{k}"          # nodes are excluded by name
    const = {i.name: i for i in model.graph.initializer}
    # A constant of signed ones and zeros (the rotary half turn, `DeploymentStep.half_turn`) is
    # exact and cheap in float32; quantizing it would only add the activation's rounding.
    exact = [n.name for n in model.graph.node if is_signed_permutation(n, const)]
    named = Path(dst).with_suffix(".named.onnx")
    onnx.save(model, str(named))
    # its advice to run shape-inference pre-processing first: the graph quantizes without it
    quiet = logging.getLogger().level
    logging.getLogger().setLevel(logging.ERROR)
    try:
        quantize_dynamic(str(named), str(dst), op_types_to_quantize=["MatMul", "Gemm"],
                         weight_type=QuantType.QInt8, reduce_range=True, nodes_to_exclude=exact)
    finally:
        logging.getLogger().setLevel(quiet)
        named.unlink(missing_ok=True)


def is_signed_permutation(node, constants: dict) -> bool:
    """True for a MatMul/Gemm whose constant second input holds only -1, 0 and 1."""
    from onnx import numpy_helper
    if node.op_type not in ("MatMul", "Gemm") or len(node.input) < 2 or node.input[1] not in constants:
        return False
    return bool(np.isin(numpy_helper.to_array(constants[node.input[1]]), (-1.0, 0.0, 1.0)).all())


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


def state_names(session) -> tuple[str, ...]:
    """The state an exported step carries (exports without the key are BWM steps)."""
    return tuple(read_metadata(session).get("state_names", STATE_NAMES))


def initial_state_from_metadata(session):
    """`DeploymentStep.initial_state` (or the MLP step's) rebuilt from an exported model's metadata."""
    meta = read_metadata(session)

    def initial(n: int):
        if tuple(meta.get("state_names", STATE_NAMES)) != STATE_NAMES:
            return (np.zeros(n, np.int64),)                      # the MLP step: the episode position
        kv = (meta["layers"], n, meta["heads"], meta["window"], meta["head_dim"])
        k, d = meta["gmm_components"], meta["latent_dim"]
        return (np.zeros(kv, np.float32), np.zeros(kv, np.float32),
                np.full((n, meta["window"]), -1, np.int64), np.zeros(n, np.int64),
                np.zeros((n, k), np.float32), np.zeros((n, k, d), np.float32), np.zeros((n, k, d), np.float32))
    return initial


def export_checkpoint(checkpoint: str | Path, out: str | Path, radius: float = 3.0,
                      filter_commands: bool = True, weights: str = "float32") -> Path:
    """`wbc export`: load a checkpoint (BWM or MLP), export its deployment step with `weights`,
    check it runs in onnxruntime. An MLP has no command filter: `radius` does not apply."""
    from wbc.mlp_policy import MLPDeploymentStep, is_world_model
    from wbc.train import TrainError, load_model
    _require()
    try:
        model = load_model(checkpoint)
    except TrainError as error:
        raise ExportError(str(error)) from error
    step = DeploymentStep(model, radius, filter_commands) if is_world_model(model) else MLPDeploymentStep(model)
    path = export_onnx(step, out, weights=weights)
    onnx_session(path)                        # fail here, not on the robot, if it does not load
    return path
