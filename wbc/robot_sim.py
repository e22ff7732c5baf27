"""Simulation scene: the G1 MJCF + PD position actuators + a floor plane + a pool of box slots.

Built once with `mujoco.MjSpec`; every environment then gets its own copy of the compiled
`MjModel` (a few hundred kB without the visual meshes), so per-environment domain randomization
(friction, masses, CoM) and per-episode terrain boxes are plain writes into that env's model.

PD gains follow mjlab's rule from the motor's reflected inertia (armature):
``kp = armature * w^2``, ``kd = 2 * zeta * armature * w`` with ``w = 2 pi 10 Hz``, ``zeta = 2``;
action scale ``0.25 * effort_limit / kp``. Motor facts (rotor inertias, gear stages, effort
limits) are Unitree's figures as published in mjlab's G1 constants.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from terrainforge.motion import G1_JOINT_NAMES
from terrainforge.stages.replay import CONTACT_LINKS
from terrainforge.robot import resolve_robot_path
from wbc.layout import NUM_JOINTS, TRACKED_BODIES

NATURAL_FREQ = 2.0 * np.pi * 10.0
DAMPING_RATIO = 2.0
PARK_Z = -50.0  # unused box slots sit this far below the floor


def reflected_inertia(rotor_inertias: tuple[float, float, float], gears: tuple[float, float, float]) -> float:
    """Armature of a motor with a two-stage planetary gearbox: each stage's rotor inertia
    reflected through the gear ratios that follow it."""
    r1, r2, r3 = rotor_inertias
    _, g2, g3 = gears
    return r1 * (g2 * g3) ** 2 + r2 * g3 ** 2 + r3


#: motor type -> (armature kg m^2, effort limit N m)
MOTORS: dict[str, tuple[float, float]] = {
    "5020": (reflected_inertia((0.139e-4, 0.017e-4, 0.169e-4), (1.0, 1 + 46 / 18, 1 + 56 / 16)), 25.0),
    "7520_14": (reflected_inertia((0.489e-4, 0.098e-4, 0.533e-4), (1.0, 4.5, 1 + 48 / 22)), 88.0),
    "7520_22": (reflected_inertia((0.489e-4, 0.109e-4, 0.738e-4), (1.0, 4.5, 5.0)), 139.0),
    "4010": (reflected_inertia((0.068e-4, 0.0, 0.0), (1.0, 5.0, 5.0)), 5.0),
}
MOTORS["2x5020"] = (2 * MOTORS["5020"][0], 2 * MOTORS["5020"][1])  # ankles, waist roll/pitch: 4-bar linkage


def motor_type(joint: str) -> str:
    if "ankle" in joint or joint in ("waist_roll_joint", "waist_pitch_joint"):
        return "2x5020"
    if "hip_pitch" in joint or "hip_yaw" in joint or joint == "waist_yaw_joint":
        return "7520_14"
    if "hip_roll" in joint or "knee" in joint:
        return "7520_22"
    if "wrist_pitch" in joint or "wrist_yaw" in joint:
        return "4010"
    return "5020"  # shoulders, elbows, wrist roll


def pd_gains() -> dict[str, np.ndarray]:
    """Per joint (G1 order): armature, effort limit, kp, kd, action scale."""
    arm = np.array([MOTORS[motor_type(j)][0] for j in G1_JOINT_NAMES])
    effort = np.array([MOTORS[motor_type(j)][1] for j in G1_JOINT_NAMES])
    kp = arm * NATURAL_FREQ ** 2
    kd = 2.0 * DAMPING_RATIO * arm * NATURAL_FREQ
    return {"armature": arm, "effort": effort, "kp": kp, "kd": kd, "action_scale": 0.25 * effort / kp}


#: mjlab's "knees bent" standing keyframe (root height 0.76 m).
KNEES_BENT = {
    "hip_pitch": -0.312, "knee": 0.669, "ankle_pitch": -0.363, "elbow": 0.6,
    "left_shoulder_roll": 0.2, "right_shoulder_roll": -0.2, "shoulder_pitch": 0.2,
}


def default_joint_pose(name: str = "knees_bent") -> np.ndarray:
    """Default joint pose (29, G1 order): ``zero`` (the MJCF's qpos0) or ``knees_bent``."""
    q = np.zeros(NUM_JOINTS)
    if name == "zero":
        return q
    if name != "knees_bent":
        raise ValueError(f"unknown default pose {name!r} (zero | knees_bent)")
    for i, joint in enumerate(G1_JOINT_NAMES):
        base = joint.removesuffix("_joint")
        for key, value in KNEES_BENT.items():
            if base == key or base.endswith("_" + key) and not key.startswith(("left", "right")):
                q[i] = value
    return q


ANCHOR_BODY = "pelvis"
HEAD_BODY, HEAD_OFFSET = "torso_link", np.array([0.0, 0.0, 0.43])  # the head collision sphere
WRIST_BODIES = ("left_wrist_yaw_link", "right_wrist_yaw_link")
FOOT_BODIES = ("left_ankle_roll_link", "right_ankle_roll_link")
EE_BODIES = FOOT_BODIES + WRIST_BODIES
#: bodies whose contacts are always wanted (feet, hands); other robot bodies touching the floor, a
#: box or each other are "undesired", except on a box that their own contacts made (`box_link_mask`)
ALLOWED_CONTACT_BODIES = FOOT_BODIES + WRIST_BODIES
MASS_BODIES = ("torso_link",) + WRIST_BODIES


def link_bodies(links) -> tuple[str, ...]:
    """Robot bodies of terrainforge contact-link groups (``Primitive.links``, e.g. "left_shin")."""
    wanted = set(links)
    return tuple(body for body, group in CONTACT_LINKS.items() if group in wanted)


@dataclass
class SceneLayout:
    """Indices into the compiled scene model (same for every env copy)."""

    model: mujoco.MjModel
    joint_qpos: np.ndarray        # (29,) qpos address of each joint, G1 order
    joint_dof: np.ndarray         # (29,) dof address of each joint
    actuator_of_joint: np.ndarray  # (29,) actuator index driving joint i
    tracked_body: np.ndarray      # (14,) body ids of TRACKED_BODIES
    anchor_body: int
    torso_body: int
    floor_geom: int
    box_geoms: np.ndarray         # (K,) geom ids of the box slot pool
    robot_collision_geoms: np.ndarray
    robot_geom_mask: np.ndarray   # (ngeom,) bool: geom belongs to the robot
    undesired_body_mask: np.ndarray  # (nbody,) bool
    torso_acc_sensor: int         # sensordata address of the torso accelerometer
    joint_lower: np.ndarray
    joint_upper: np.ndarray
    gains: dict


def build_spec(robot: str | Path | None = None, num_box_slots: int = 8,
               keep_visual: bool = False) -> mujoco.MjSpec:
    """G1 + floor + K parked box slots + position actuators (joint order) + torso accelerometer."""
    spec = mujoco.MjSpec.from_file(str(resolve_robot_path(robot)))
    # Solver as mjlab's G1 tracking task sets it: 200 Hz, implicit-in-velocity integration of the
    # PD damping (explicit Euler takes kd * dt / I ~ 1.1-1.3 on the light ankle and wrist joints,
    # at the edge of ringing), 10 solver / 20 line-search iterations; but elliptic friction cones:
    # a pyramid's facets bound the tangential force by mu * (|f_x| + |f_y|) per edge pair and
    # couple it to the normal force, so at the low end of the randomized friction (0.3) a standing
    # foot's contacts alternate between sticking and slipping every few steps (ankle acc^2 median
    # ~1e4 under PD at the default pose, 4-5 with elliptic cones, the same as at friction 1.0).
    spec.option.timestep = 0.005
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.iterations = 10
    spec.option.ls_iterations = 20
    # The box slots move per episode, but the world body's midphase BVH is built at compile time
    # from their parked poses: with midphase on, a moved box would be missed. The world has only
    # floor + K boxes, so the (cheap) broad phase alone is enough.
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_MIDPHASE
    if not keep_visual:
        for geom in list(spec.geoms):
            if geom.contype == 0 and geom.conaffinity == 0:
                spec.delete(geom)
        for mesh in list(spec.meshes):
            spec.delete(mesh)
    for sensor in list(spec.sensors):
        spec.delete(sensor)
    gains = pd_gains()
    for i, name in enumerate(G1_JOINT_NAMES):
        joint = spec.joint(name)
        joint.armature = float(gains["armature"][i])
        act = spec.add_actuator()
        act.name = name.removesuffix("_joint")
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        act.target = name
        act.set_to_position(kp=float(gains["kp"][i]), kv=float(gains["kd"][i]))
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-float(gains["effort"][i]), float(gains["effort"][i])]
        # PD targets are clipped to the joint's range: a target beyond it is unreachable and only
        # drives the joint into its stop (impulsive limit contacts, see docs/wbc-env.md).
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.ctrlrange = [float(joint.range[0]), float(joint.range[1])]
    # Foot capsules: full friction cone, priority over whatever they touch (as mjlab does).
    for geom in spec.geoms:
        if geom.name.endswith("_collision") and "foot" in geom.name:
            geom.condim = 3
            geom.priority = 1
    world = spec.worldbody
    floor = world.add_geom()
    floor.name = "floor"
    floor.type = mujoco.mjtGeom.mjGEOM_PLANE
    floor.size = [0.0, 0.0, 0.05]
    floor.condim = 3
    for k in range(num_box_slots):
        box = world.add_geom()
        box.name = f"box_slot_{k}"
        box.type = mujoco.mjtGeom.mjGEOM_BOX
        box.size = [0.1, 0.1, 0.1]
        box.pos = [0.0, 0.0, PARK_Z - 3.0 * k]
        box.condim = 3
        box.rgba = [0.55, 0.45, 0.35, 1.0]
    sensor = spec.add_sensor()
    sensor.name = "torso_acc"
    sensor.type = mujoco.mjtSensor.mjSENS_ACCELEROMETER
    sensor.objtype = mujoco.mjtObj.mjOBJ_SITE
    sensor.objname = "imu_in_torso"
    return spec


def build_scene(robot: str | Path | None = None, num_box_slots: int = 8) -> SceneLayout:
    model = build_spec(robot, num_box_slots).compile()
    jq = np.array([model.jnt_qposadr[model.joint(n).id] for n in G1_JOINT_NAMES])
    jd = np.array([model.jnt_dofadr[model.joint(n).id] for n in G1_JOINT_NAMES])
    act_of = np.full(NUM_JOINTS, -1)
    for a in range(model.nu):
        j = model.actuator_trnid[a, 0]
        act_of[list(jd).index(model.jnt_dofadr[j])] = a
    assert (act_of >= 0).all()
    body = lambda n: model.body(n).id  # noqa: E731
    geom_body = model.geom_bodyid
    robot_geom = geom_body > 0
    collision = np.where(robot_geom & ((model.geom_contype | model.geom_conaffinity) > 0))[0]
    undesired = np.ones(model.nbody, bool)
    undesired[0] = False
    for n in ALLOWED_CONTACT_BODIES:
        undesired[body(n)] = False
    jids = [model.joint(n).id for n in G1_JOINT_NAMES]
    return SceneLayout(
        model=model, joint_qpos=jq, joint_dof=jd, actuator_of_joint=act_of,
        tracked_body=np.array([body(n) for n in TRACKED_BODIES]),
        anchor_body=body(ANCHOR_BODY), torso_body=body("torso_link"),
        floor_geom=model.geom("floor").id,
        box_geoms=np.array([model.geom(f"box_slot_{k}").id for k in range(num_box_slots)], int),
        robot_collision_geoms=collision, robot_geom_mask=robot_geom,
        undesired_body_mask=undesired,
        torso_acc_sensor=int(model.sensor_adr[model.sensor("torso_acc").id]),
        joint_lower=model.jnt_range[jids, 0].copy(), joint_upper=model.jnt_range[jids, 1].copy(),
        gains=pd_gains())


def copy_model(model: mujoco.MjModel) -> mujoco.MjModel:
    return copy.deepcopy(model)


def set_boxes(model: mujoco.MjModel, layout: SceneLayout, centers: np.ndarray,
              half_sizes: np.ndarray, quats: np.ndarray) -> None:
    """Place the first len(centers) box slots; park the rest far below the floor.

    The bounding radius and AABB of each slot are updated too (collision broad phase uses them).
    """
    k = len(centers)
    slots = layout.box_geoms
    if k > len(slots):
        raise ValueError(f"{k} boxes but only {len(slots)} slots")
    for i, g in enumerate(slots):
        if i < k:
            pos, hs, q = centers[i], np.maximum(half_sizes[i], 1e-3), quats[i]
        else:
            pos, hs, q = np.array([0.0, 0.0, PARK_Z - 3.0 * i]), np.full(3, 0.1), np.array([1.0, 0, 0, 0])
        model.geom_pos[g] = pos
        model.geom_quat[g] = q / np.linalg.norm(q)
        model.geom_size[g] = hs
        model.geom_rbound[g] = float(np.linalg.norm(hs))
        model.geom_aabb[g] = np.concatenate([np.zeros(3), hs])


def lowest_collision_z(model: mujoco.MjModel, data: mujoco.MjData, geoms: np.ndarray) -> float:
    """Lowest world z of the robot's collision proxies (spheres and capsules; boxes by corners)
    after `mj_kinematics` — the analytic whole-body proxy used to place fallen robots.
    Vectorized over the geoms (other geom types use their bounding radius)."""
    geoms = np.asarray(geoms)
    t, size = model.geom_type[geoms], model.geom_size[geoms]
    c_z = data.geom_xpos[geoms, 2]
    r = data.geom_xmat[geoms].reshape(-1, 3, 3)
    z = c_z - model.geom_rbound[geoms]
    sphere = t == mujoco.mjtGeom.mjGEOM_SPHERE
    capsule = t == mujoco.mjtGeom.mjGEOM_CAPSULE
    box = t == mujoco.mjtGeom.mjGEOM_BOX
    z = np.where(sphere, c_z - size[:, 0], z)
    z = np.where(capsule, c_z - np.abs(r[:, 2, 2]) * size[:, 1] - size[:, 0], z)
    z = np.where(box, c_z - np.einsum("gk,gk->g", np.abs(r[:, 2, :]), size), z)
    return float(z.min())


def lift_out_of_contact(model: mujoco.MjModel, data: mujoco.MjData, robot_geom_mask: np.ndarray,
                        clearance: float = 1e-3, max_rounds: int = 8) -> float:
    """Raise the floating base until no robot collision geom penetrates the world (floor, boxes).

    MuJoCo's narrow phase gives each penetrating pair's depth (``contact.dist < 0``); the base is
    raised by the deepest one plus `clearance` and the test repeated (a lift can only reduce a
    floor or box-top penetration; a box side may need another round). Returns the total lift (m).
    Leaves `data` after `mj_kinematics` and collision detection at the new pose."""
    lifted = 0.0
    for _ in range(max_rounds):
        mujoco.mj_kinematics(model, data)
        mujoco.mj_collision(model, data)
        nc = data.ncon
        if not nc:
            break
        geoms = data.contact.geom[:nc]
        robot = robot_geom_mask[geoms]
        with_world = robot[:, 0] ^ robot[:, 1]          # robot vs floor/box, not self-contacts
        depth = -data.contact.dist[:nc][with_world]
        if not len(depth) or depth.max() <= 0.0:
            break
        dz = float(depth.max()) + clearance
        data.qpos[2] += dz
        lifted += dz
    return lifted
