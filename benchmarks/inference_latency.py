"""Per-step inference latency of the deployed policy (batch 1, one CPU thread, 50 Hz control):
torch (`wbc.deploy.DeploymentStep`, the training model's cached `TrackingPolicy` for reference)
against onnxruntime running its export, in one run, interleaved round by round.

    python benchmarks/inference_latency.py --preset paper --steps 500 --rounds 3

Each timed step is one control step: observation in, action and KV cache out, command filter
included. Prints median / p90 / p99 per step (ms), the share of the 20 ms control period and the
ratio torch / onnxruntime measured in the same rounds. Target: <= 1 ms per step.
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
        backends["onnxruntime"] = DeployedPolicy.from_onnx(export_onnx(DeploymentStep(model), tmp / "p.onnx"), threads=1)
    except Exception as error:                       # onnx extra missing: torch only, say so
        print(f"note: onnxruntime skipped ({error})")
    times = {k: [] for k in backends}
    cpu_times = {k: [] for k in backends}
    for _ in range(args.rounds):
        for name, policy in backends.items():
            policy.reset(num_envs=1)
            wall, cpu = time_steps(policy, inputs)
            times[name].append(wall[args.warmup:])
            cpu_times[name].append(cpu[args.warmup:])
    print(f"preset {args.preset} ({model.policy_parameters() / 1e6:.2f} M policy parameters), batch 1, "
          f"1 torch / onnxruntime thread, {args.rounds} rounds x {args.steps} steps (after {args.warmup} warm-up)")
    print(f"load average at start: {os.getloadavg()[0]:.2f}")
    print(f"{'backend':22s} {'median ms':>10s} {'p90 ms':>8s} {'p99 ms':>8s} {'% of 20 ms':>10s} "
          f"{'CPU median':>10s} {'<= 1 ms':>8s}")
    med = {}
    for name, rounds in times.items():
        t = np.concatenate(rounds)
        med[name] = [float(np.median(r)) for r in rounds]
        m = float(np.median(t))
        c = float(np.median(np.concatenate(cpu_times[name])))
        print(f"{name:22s} {m:10.3f} {np.percentile(t, 90):8.3f} {np.percentile(t, 99):8.3f} "
              f"{100 * m / PERIOD_MS:10.1f} {c:10.3f} {'yes' if m <= 1.0 else 'no':>8s}")
    if "onnxruntime" in med:
        ratios = [a / b for a, b in zip(med["torch deploy step"], med["onnxruntime"])]
        print("torch deploy step / onnxruntime (same round medians): " + ", ".join(f"{r:.2f}" for r in ratios))


if __name__ == "__main__":
    main()
