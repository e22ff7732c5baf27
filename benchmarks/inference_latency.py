"""Per-step inference latency of the deployed policy (batch 1, one CPU thread, 50 Hz control):
torch (`wbc.deploy.DeploymentStep`, the training model's cached `TrackingPolicy` for reference)
against onnxruntime running its export with float32 and with int8 weights (`wbc export --weights
int8`), in one run, interleaved round by round.

    python benchmarks/inference_latency.py --preset paper --steps 500 --rounds 3

Each timed step is one control step: observation in, action and KV cache out, command filter
included. Prints median / p90 / p99 per step (ms, wall clock), this thread's CPU-time median, the
share of the 20 ms control period and the ratios measured in the same rounds. Target: <= 1 ms per
step, judged on the CPU-time median: on a shared machine the wall clock also counts the time the
thread waited for a core, which a dedicated control core does not have.

Two further rows bound what any export of these weights can reach: "weights alone" runs one
batch-1 MatMul per weight matrix of the step (same shapes, nothing else) in onnxruntime, in
float32 and int8. At batch 1 a step reads every weight once and does little else with it, so the
float32 floor above 1 ms (or near it) says float32 cannot meet the target on this CPU whatever
the graph around the weights does.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from wbc.config import PRESETS
from wbc.deploy import DeployedPolicy, DeploymentStep
from wbc.model import BehaviorWorldModel, TrackingPolicy

PERIOD_MS = 20.0
TARGET_MS = 1.0


def time_steps(policy, inputs) -> tuple[np.ndarray, np.ndarray]:
    """Wall-clock and this thread's CPU milliseconds of each `act` over the input sequence (CPU
    time leaves out the time the thread waited for a core: on a loaded machine it is the closer
    figure for a dedicated control core)."""
    wall, cpu = np.empty(len(inputs)), np.empty(len(inputs))
    for i, (prop, prev, ref) in enumerate(inputs):
        t0, c0 = time.perf_counter(), time.thread_time()
        policy.act(prop, prev, ref)
        wall[i], cpu[i] = (time.perf_counter() - t0) * 1e3, (time.thread_time() - c0) * 1e3
    return wall, cpu


class WeightsAlone:
    """One batch-1 MatMul per MatMul/Gemm weight of an exported step, nothing else, in
    onnxruntime on one thread (same `reset` / `act` as a policy; `act` ignores its inputs)."""

    def __init__(self, exported: Path, out: Path, int8: bool):
        import onnx
        from onnx import TensorProto, helper, numpy_helper

        from wbc.export_onnx import is_signed_permutation, onnx_session, quantize_weights
        model = onnx.load(str(exported))
        init = {i.name: i for i in model.graph.initializer}
        weights = []
        for node in model.graph.node:
            if node.op_type not in ("MatMul", "Gemm") or node.input[1] not in init or is_signed_permutation(node, init):
                continue
            w = numpy_helper.to_array(init[node.input[1]])
            trans_b = any(a.name == "transB" and a.i for a in node.attribute)
            weights.append(np.ascontiguousarray(w.T if trans_b else w, np.float32))   # (in, out)
        nodes, inputs, outputs, inits = [], [], [], []
        for k, w in enumerate(weights):
            inputs.append(helper.make_tensor_value_info(f"x{k}", TensorProto.FLOAT, [1, w.shape[0]]))
            outputs.append(helper.make_tensor_value_info(f"y{k}", TensorProto.FLOAT, [1, w.shape[1]]))
            inits.append(numpy_helper.from_array(w, f"w{k}"))
            nodes.append(helper.make_node("MatMul", [f"x{k}", f"w{k}"], [f"y{k}"], name=f"matmul_{k}"))
        graph = helper.make_graph(nodes, "weights_alone", inputs, outputs, inits)
        proto = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
        proto.ir_version = model.ir_version
        path = out / "weights_alone.onnx"
        onnx.save(proto, str(path))
        if int8:
            quantize_weights(path, out / "weights_alone_int8.onnx")
            path = out / "weights_alone_int8.onnx"
        self.session = onnx_session(path, threads=1)
        rng = np.random.default_rng(0)
        self.feed = {f"x{k}": rng.normal(size=(1, w.shape[0])).astype(np.float32) for k, w in enumerate(weights)}
        self.megabytes = sum(w.size for w in weights) * (1 if int8 else 4) / 1e6

    def reset(self, num_envs: int = 1) -> None:
        pass

    def act(self, *_):
        return self.session.run(None, self.feed)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="paper", choices=sorted(PRESETS))
    ap.add_argument("--steps", type=int, default=500, help="timed steps per backend and round")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--warmup", type=int, default=50)
    args = ap.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    model = BehaviorWorldModel(PRESETS[args.preset]).eval()
    rng = np.random.default_rng(0)
    n = args.steps + args.warmup
    inputs = [(rng.normal(size=(1, 67)).astype(np.float32), rng.normal(size=(1, 29)).astype(np.float32),
               rng.normal(size=(1, 440)).astype(np.float32)) for _ in range(n)]
    backends = {"torch deploy step": DeployedPolicy.from_model(model)}
    cached = TrackingPolicy(model)
    backends["torch TrackingPolicy"] = cached
    try:
        from wbc.export_onnx import export_onnx
        tmp = Path(tempfile.mkdtemp())
        step = DeploymentStep(model)
        f32 = export_onnx(step, tmp / "p.onnx")
        backends["onnxruntime float32"] = DeployedPolicy.from_onnx(f32, threads=1)
        backends["onnxruntime int8"] = DeployedPolicy.from_onnx(export_onnx(step, tmp / "q.onnx", weights="int8"), threads=1)
        backends["weights alone float32"] = WeightsAlone(f32, tmp, int8=False)
        backends["weights alone int8"] = WeightsAlone(f32, tmp, int8=True)
    except Exception as error:                       # onnx extra missing: torch only, say so
        print(f"note: onnxruntime skipped ({error})")
    times = {k: [] for k in backends}
    cpu_times = {k: [] for k in backends}
    load = [os.getloadavg()[0]]
    for _ in range(args.rounds):
        for name, policy in backends.items():
            policy.reset(num_envs=1)
            wall, cpu = time_steps(policy, inputs)
            times[name].append(wall[args.warmup:])
            cpu_times[name].append(cpu[args.warmup:])
        load.append(os.getloadavg()[0])
    print(f"preset {args.preset} ({model.policy_parameters() / 1e6:.2f} M policy parameters), batch 1, "
          f"1 torch / onnxruntime thread, {args.rounds} rounds x {args.steps} steps (after {args.warmup} warm-up)")
    print(f"load average (1 min) at start and after each round: {', '.join(f'{x:.2f}' for x in load)} "
          f"on {os.cpu_count()} cores")
    for name in ("weights alone float32", "weights alone int8"):
        if name in backends:
            print(f"{name}: {backends[name].megabytes:.1f} MB of weights read per step")
    print(f"{'backend':24s} {'median ms':>10s} {'p90 ms':>8s} {'p99 ms':>8s} {'CPU median':>10s} "
          f"{'% of 20 ms':>10s} {'<= 1 ms':>8s}")
    med = {}
    for name, rounds in times.items():
        t = np.concatenate(rounds)
        med[name] = [float(np.median(r)) for r in cpu_times[name]]
        m = float(np.median(t))
        c = float(np.median(np.concatenate(cpu_times[name])))
        print(f"{name:24s} {m:10.3f} {np.percentile(t, 90):8.3f} {np.percentile(t, 99):8.3f} {c:10.3f} "
              f"{100 * c / PERIOD_MS:10.1f} {'yes' if c <= TARGET_MS else 'no':>8s}")

    def ratios(a: str, b: str) -> None:
        if a in med and b in med:
            print(f"{a} / {b} (CPU medians, same rounds): "
                  + ", ".join(f"{x / y:.2f}" for x, y in zip(med[a], med[b])))
    ratios("torch deploy step", "onnxruntime float32")
    ratios("onnxruntime float32", "onnxruntime int8")


if __name__ == "__main__":
    main()
