"""Domain randomization (the report's table): startup writes into each env's own MjModel, and
interval events (pushes, persistent wrist/torso wrenches, root-translation mask) drawn per env.

MuJoCo has one sliding-friction coefficient per contact: we draw static and dynamic friction from
the report's ranges, clamp dynamic <= static (as PhysX materials require) and use the dynamic one,
on every collision geom of the robot and the terrain alike (MuJoCo takes the max / the priority
geom's value, so equal values make the draw exact). Restitution e becomes the damping ratio of the
contact spring, zeta = -ln e / sqrt(pi^2 + ln^2 e) (zeta = 1 for e = 0), floored at
``cfg.contact_min_damping_ratio`` (0.7): MuJoCo's soft contact has no bounce threshold (PhysX ignores
restitution below one), so an underdamped contact spring rings on every *resting* contact. With
zeta = 0.22 (e = 0.5) a robot standing still with zero actions shows ankle accelerations of
~600 rad/s^2 RMS (sum of squares ~1.7e6 vs ~40 at zeta = 1), and the report's ankle-acceleration
penalty (-2.5e-6) alone then outweighs the tracking rewards; at zeta >= 0.7 the ringing is gone
(sum of squares < 100).
"""

from __future__ import annotations

import mujoco
import numpy as np

from wbc.robot_sim import MASS_BODIES, SceneLayout, WRIST_BODIES

WRENCH_BODIES = ("torso_link",) + WRIST_BODIES


def restitution_to_damping_ratio(e: float) -> float:
    if e <= 1e-6:
        return 1.0
    le = np.log(e)
    return float(-le / np.sqrt(np.pi ** 2 + le ** 2))


def randomize_model(model: mujoco.MjModel, layout: SceneLayout, rng: np.random.Generator, cfg) -> dict:
    """Startup randomization of one env's model; returns what was drawn (incl. joint offsets)."""
    static = rng.uniform(*cfg.friction_static)
    dynamic = min(rng.uniform(*cfg.friction_dynamic), static)
    rest = rng.uniform(*cfg.restitution)
    geoms = np.concatenate([layout.robot_collision_geoms, [layout.floor_geom], layout.box_geoms])
    model.geom_friction[geoms, 0] = dynamic
    model.geom_solref[geoms, 0] = 0.02
    zeta = max(restitution_to_damping_ratio(rest), float(getattr(cfg, "contact_min_damping_ratio", 0.0)))
    model.geom_solref[geoms, 1] = zeta
    scales = {}
    for name in MASS_BODIES:
        b = model.body(name).id
        s = rng.uniform(*cfg.mass_scale)
        model.body_mass[b] *= s
        model.body_inertia[b] *= s
        scales[name] = s
    torso = layout.torso_body
    com = np.array([rng.uniform(-cfg.torso_com_x, cfg.torso_com_x),
                    rng.uniform(-cfg.torso_com_yz, cfg.torso_com_yz),
                    rng.uniform(-cfg.torso_com_yz, cfg.torso_com_yz)])
    model.body_ipos[torso] += com
    offsets = rng.uniform(-cfg.joint_offset, cfg.joint_offset, 29)
    mujoco.mj_setConst(model, mujoco.MjData(model))  # keep derived quantities consistent
    return {"friction": dynamic, "friction_static": static, "restitution": rest, "contact_damping_ratio": zeta,
            "mass_scale": scales, "torso_com": com, "joint_offset": offsets}


def interval_steps(rng: np.random.Generator, n: int, seconds: tuple, dt: float) -> np.ndarray:
    lo, hi = seconds
    return np.maximum(1, np.round(rng.uniform(lo, hi, n) / dt)).astype(np.int64)


def push_velocity(rng: np.random.Generator, n: int, cfg) -> np.ndarray:
    """(n, 6) root velocity increments: linear x y z (world), angular roll pitch yaw (root frame)."""
    hi = np.array([cfg.push_lin_xy, cfg.push_lin_xy, cfg.push_lin_z,
                   cfg.push_ang_rp, cfg.push_ang_rp, cfg.push_ang_yaw])
    return rng.uniform(-hi, hi, (n, 6))


def external_wrench(rng: np.random.Generator, n: int, cfg) -> np.ndarray:
    """(n, 3, 6) persistent force (N) and torque (N m) on torso and both wrists."""
    f = rng.uniform(-cfg.force_max, cfg.force_max, (n, len(WRENCH_BODIES), 3))
    t = rng.uniform(-cfg.torque_max, cfg.torque_max, (n, len(WRENCH_BODIES), 3))
    return np.concatenate([f, t], axis=-1)


def root_translation_mask(rng: np.random.Generator, n: int, prob: float) -> np.ndarray:
    return rng.random(n) < prob


def reference_noise(rng: np.random.Generator, shape: tuple, amplitude: float) -> np.ndarray:
    return rng.uniform(-amplitude, amplitude, shape).astype(np.float32)
