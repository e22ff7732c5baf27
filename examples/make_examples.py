"""Write the three synthetic example clips (qpos npz + ground-truth terrain JSON + PNG preview).

    python examples/make_examples.py [--out examples/motions]

Deterministic: each clip uses its family's default parameters and a fixed seed.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from terrainforge.synth import check, motions

SEEDS = {"step_up_box": 11, "climb_stairs": 12, "sit_on_seat": 13}
FPS = 50.0


def make_clip(name: str):
    fn, params = motions.FAMILIES[name]
    qpos, terrain = fn(params(), np.random.default_rng(SEEDS[name]))
    terrain.meta["seed"] = SEEDS[name]
    return qpos, terrain


def write_clip(out: Path, name: str, qpos: np.ndarray, terrain) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{name}.npz"
    np.savez(path, fps=np.float32(FPS), qpos=qpos.astype(np.float32))
    terrain.to_json(out / f"{name}.terrain.json")
    return path


def preview(path: Path, name: str, qpos: np.ndarray, terrain) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon, Rectangle

    soles = check.sole_points(qpos)
    fig, (side, top) = plt.subplots(2, 1, figsize=(9, 7), constrained_layout=True)
    for box in terrain.boxes:
        c = box.corners()
        side.add_patch(Rectangle((c[:, 0].min(), c[:, 2].min()), np.ptp(c[:, 0]), np.ptp(c[:, 2]),
                                 fc="0.85", ec="0.3"))
        top.add_patch(Polygon(box.top_face_polygon(), closed=True, fc="0.85", ec="0.3"))
    side.axhline(terrain.floor_z, color="0.3", lw=1)
    for k, (label, color) in enumerate((("left sole", "tab:blue"), ("right sole", "tab:red"))):
        side.plot(soles[k, :, 0], soles[k, :, 2], color=color, lw=1, label=label)
        top.plot(soles[k, :, 0], soles[k, :, 1], color=color, lw=1)
    side.plot(qpos[:, 0], qpos[:, 2], color="tab:green", lw=1, label="pelvis")
    top.plot(qpos[:, 0], qpos[:, 1], color="tab:green", lw=1)
    for ax, ylabel in ((side, "z [m]"), (top, "y [m]")):
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    side.legend(loc="upper left", fontsize=8)
    side.set_title(f"{name}: {len(qpos)} frames ({len(qpos) / FPS:.1f} s), side view")
    top.set_title("top view")
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "motions")
    args = ap.parse_args(argv)
    from terrainforge.loaders import load_motion
    for name in SEEDS:
        qpos, terrain = make_clip(name)
        path = write_clip(args.out, name, qpos, terrain)
        preview(args.out / f"{name}.png", name, qpos, terrain)
        motion = load_motion(path)
        assert motion.qpos.shape == qpos.shape, (motion.qpos.shape, qpos.shape)
        pen = check.max_penetration(motion.qpos, terrain)
        print(f"{path}: {len(qpos)} frames, {len(qpos) / FPS:.2f} s, max penetration {pen * 1000:.2f} mm, "
              f"joint-limit excess {check.joint_limit_violation(motion.qpos):.2e} rad")


if __name__ == "__main__":
    main()
