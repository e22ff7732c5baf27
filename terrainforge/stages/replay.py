"""Stage 2, replay: kinematic replay of a motion in MuJoCo, with surface samples on contact links.

The G1's collision proxies are capsules and spheres, so the robot at every frame is a set of
world-space segments with radii (`seg_a`, `seg_b`, `radius`), and surface samples are drawn
area-uniformly on the proxies of the contact-relevant links, each with its outward normal.
Positions are produced on demand per sample chunk so that long clips do not hold (T, S, 3) arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from terrainforge.kinematics import kinematics
from terrainforge.motion import Motion
from terrainforge.links import links_param
from terrainforge.paramspec import param
from terrainforge.stages.evidence import FramePoses, Replay

# Body name -> contact link group. Bodies not listed (head, upper arms, small links) still count
# as robot volume for the penetration tests, but carry no samples.
CONTACT_LINKS: dict[str, str] = {
    "left_ankle_roll_link": "left_foot", "right_ankle_roll_link": "right_foot",
    "left_knee_link": "left_shin", "right_knee_link": "right_shin",
    "left_hip_yaw_link": "left_thigh", "right_hip_yaw_link": "right_thigh",
    "left_hip_roll_link": "left_hip", "right_hip_roll_link": "right_hip",
    "pelvis": "pelvis",
    "torso_link": "torso",
    "left_elbow_link": "left_forearm", "right_elbow_link": "right_forearm",
    "left_wrist_pitch_link": "left_forearm", "right_wrist_pitch_link": "right_forearm",
    "left_wrist_yaw_link": "left_hand", "right_wrist_yaw_link": "right_hand",
}
NON_CONTACT_GEOMS = {"head_collision"}
# frames replayed at a time (the collision geoms' poses of a block: about 3.4 KB a frame)
REPLAY_BLOCK = 1024
# The G1's foot proxies are a 2 cm sole plate; the real foot rises ~6 cm above the sole. These extra
# capsules (body frame: end, end, radius) fill that volume for the penetration tests only.
EXTRA_VOLUMES: dict[str, tuple[tuple[tuple[float, float, float], tuple[float, float, float], float], ...]] = {
    "left_ankle_roll_link": (((-0.04, 0.0, -0.011), (0.11, 0.0, -0.011), 0.021),),
    "right_ankle_roll_link": (((-0.04, 0.0, -0.011), (0.11, 0.0, -0.011), 0.021),),
}


@dataclass(frozen=True)
class ReplayParams:
    """Where the surface samples lie on the robot's collision proxies."""

    spacing: float = param(0.03, "mean distance between surface samples on most links (a few per "
                           "proxy width of 5-10 cm)", unit="m", gt=0, le=0.2)
    fine_spacing: float = param(0.012, "the same on fine_links, whose contacts with supports are lines "
                                "or small patches on the capsule proxies (soles on treads, hips and "
                                "thighs on a seat, palms on a table, shins on a kneeling pad)",
                                unit="m", gt=0, le=0.2)
    fine_links: tuple = links_param(("left_foot", "right_foot", "pelvis", "left_hip", "right_hip",
                               "left_thigh", "right_thigh", "left_hand", "right_hand",
                               "left_shin", "right_shin"), "links sampled at fine_spacing")
    seed: int = param(0, "seed of the sample placement (fixed so that runs are reproducible)", ge=0)
    capped_links: tuple = links_param(("left_foot", "right_foot", "left_hand", "right_hand", "left_hip",
                                 "right_hip", "left_shin", "right_shin"),
                                "links whose capsule end caps are sampled; elsewhere a cap is where one "
                                "proxy of a limb joins the next, inside the real limb")


def capsule_surface_samples(radius: float, half_length: float, count: int,
                            rng: np.random.Generator, caps: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Area-uniform points and outward normals on a capsule along local z (sphere: half_length 0).
    Without `caps` only the cylinder side is sampled (a sphere always keeps its whole surface)."""
    side_area = 4 * np.pi * radius * half_length
    cap_area = 4 * np.pi * radius ** 2 if caps or half_length == 0 else 0.0
    on_side = rng.random(count) < side_area / (side_area + cap_area)
    normals = rng.normal(size=(count, 3))
    normals[on_side, 2] = 0.0
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    centre_z = np.where(on_side, rng.uniform(-half_length, half_length, count),
                        np.sign(normals[:, 2]) * half_length)
    points = normals * radius
    points[:, 2] += centre_z
    return points, normals


def collision_geoms(model: mujoco.MjModel) -> np.ndarray:
    return np.array([g for g in range(model.ngeom)
                     if model.geom_contype[g] or model.geom_conaffinity[g]], dtype=int)


def sample_surfaces(model: mujoco.MjModel, params: ReplayParams):
    """Samples on the contact-relevant collision geoms, dropping those inside a sibling geom."""
    rng = np.random.default_rng(params.seed)
    geoms = collision_geoms(model)
    rest = mujoco.MjData(model)
    mujoco.mj_kinematics(model, rest)
    link_names: list[str] = []
    out_geom, out_link, out_pos, out_nrm = [], [], [], []
    for gi, g in enumerate(geoms):
        body = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, model.geom_bodyid[g])
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
        link = CONTACT_LINKS.get(body)
        if link is None or name in NON_CONTACT_GEOMS:
            continue
        radius = float(model.geom_size[g, 0])
        half = float(model.geom_size[g, 1]) if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE else 0.0
        spacing = params.fine_spacing if link in params.fine_links else params.spacing
        caps = link in params.capped_links or half == 0
        area = 4 * np.pi * radius * half + (4 * np.pi * radius ** 2 if caps else 0.0)
        count = max(8, int(np.ceil(area / spacing ** 2)))
        pts, nrm = capsule_surface_samples(radius, half, count, rng, caps)
        # Drop samples inside a proxy of the same or a neighbouring body (overlapping foot capsules;
        # a hip capsule's end inside the thigh's): there is no surface there to touch anything.
        world = rest.geom_xpos[g] + pts @ rest.geom_xmat[g].reshape(3, 3).T
        keep = np.ones(count, bool)
        for h in geoms:
            if h != g and _neighbours(model, model.geom_bodyid[g], model.geom_bodyid[h]):
                keep &= _outside(model, rest, h, world)
        if link not in link_names:
            link_names.append(link)
        out_geom.append(np.full(keep.sum(), gi))
        out_link.append(np.full(keep.sum(), link_names.index(link)))
        out_pos.append(pts[keep])
        out_nrm.append(nrm[keep])
    return (tuple(link_names), np.concatenate(out_geom), np.concatenate(out_link),
            np.concatenate(out_pos), np.concatenate(out_nrm))


_SAMPLES: dict = {}


def cached_samples(model: mujoco.MjModel, params: ReplayParams):
    """`sample_surfaces`, computed once per model and parameters (they do not depend on the clip);
    the arrays are read-only because every replay of that model shares them."""
    key = (id(model), params)
    hit = _SAMPLES.get(key)
    if hit is None or hit[0] is not model:
        if len(_SAMPLES) >= 4:
            _SAMPLES.clear()
        samples = sample_surfaces(model, params)
        for array in samples[1:]:
            array.flags.writeable = False
        hit = _SAMPLES[key] = (model, samples)
    return hit[1]


def _neighbours(model, a: int, b: int) -> bool:
    return a == b or model.body_parentid[a] == b or model.body_parentid[b] == a


def _outside(model, data, h, world: np.ndarray) -> np.ndarray:
    """Whether each world point lies outside proxy h (at the pose in `data`)."""
    local = (world - data.geom_xpos[h]) @ data.geom_xmat[h].reshape(3, 3)
    half = model.geom_size[h, 1] if model.geom_type[h] == mujoco.mjtGeom.mjGEOM_CAPSULE else 0.0
    axial = np.clip(local[:, 2], -half, half)
    dist = np.linalg.norm(local - np.stack([0 * axial, 0 * axial, axial], 1), axis=1)
    return dist >= model.geom_size[h, 0] - 1e-6


class GeomKinematics:
    """The collision geoms' world poses at any frames of a motion, by replaying those frames: what
    `Replay.geom_pos` and `geom_rot` read (`FramePoses`), so that a replay holds no (T, G) poses.
    Forward kinematics is deterministic: the same frame gives the same poses bit for bit."""

    def __init__(self, model: mujoco.MjModel, qpos: np.ndarray, geoms: np.ndarray):
        self.model, self.qpos, self.geoms = model, np.ascontiguousarray(qpos, np.float64), geoms

    def __call__(self, frames: np.ndarray, geoms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """((F, k, 3), (F, k, 3, 3)) poses of collision geoms `geoms` (indices into self.geoms) at
        the frames (F,)."""
        pos, rot, _, _ = kinematics(self.model, self.qpos, frames, self.geoms[geoms])
        return pos, rot.reshape(len(pos), -1, 3, 3)


def replay(motion: Motion, model: mujoco.MjModel, params: ReplayParams = ReplayParams()) -> Replay:
    """Kinematic replay: the capsule segments of every robot volume at every frame, the samples, and
    the collision geoms' poses (computed again when a stage reads them: `GeomKinematics`)."""
    geoms = collision_geoms(model)
    extra = [(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body), body, spec)
             for body, specs in EXTRA_VOLUMES.items() for spec in specs]
    extra = [e for e in extra if e[0] >= 0]
    extra_body = np.array([e[0] for e in extra], int)
    T, G = motion.num_frames, len(geoms)
    # Forward kinematics over a block of frames in one compiled call (`terrainforge.kinematics`,
    # bit-identical to mj_kinematics); only the segments are kept (the geoms' poses of a block
    # are dropped with it)
    half = np.where(model.geom_type[geoms] == mujoco.mjtGeom.mjGEOM_CAPSULE, model.geom_size[geoms, 1], 0.0)
    ends_a = np.array([e[2][0] for e in extra]).reshape(-1, 3)
    ends_b = np.array([e[2][1] for e in extra]).reshape(-1, 3)
    seg_a, seg_b = np.empty((T, G + len(extra), 3)), np.empty((T, G + len(extra), 3))
    qpos = np.ascontiguousarray(motion.qpos, np.float64)      # what the kernel reads (no copy)
    for start in range(0, T, REPLAY_BLOCK):
        rows = slice(start, min(T, start + REPLAY_BLOCK))
        pos, rot, body_pos, body_rot = kinematics(model, qpos, np.arange(rows.start, rows.stop),
                                                  geoms, extra_body)
        n = len(pos)
        axis = rot.reshape(n, G, 3, 3)[:, :, :, 2] * half[None, :, None]
        seg_a[rows, :G], seg_b[rows, :G] = pos - axis, pos + axis
        body_rot = body_rot.reshape(n, -1, 3, 3)
        seg_a[rows, G:] = body_pos + np.einsum("tkij,kj->tki", body_rot, ends_a)
        seg_b[rows, G:] = body_pos + np.einsum("tkij,kj->tki", body_rot, ends_b)
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}" for g in geoms]
    bodies = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, model.geom_bodyid[g]) for g in geoms]
    links = [CONTACT_LINKS.get(b, "") if n not in NON_CONTACT_GEOMS else "" for b, n in zip(bodies, names)]
    link_names, s_geom, s_link, s_pos, s_nrm = cached_samples(model, params)
    poses = GeomKinematics(model, qpos, geoms)
    return Replay(
        fps=motion.fps,
        geom_names=tuple(names) + tuple(f"{e[1]}_volume" for e in extra),
        geom_link=tuple(links) + tuple(CONTACT_LINKS.get(e[1], "") for e in extra),
        seg_a=seg_a, seg_b=seg_b,
        radius=np.concatenate([model.geom_size[geoms, 0], [e[2][2] for e in extra]]),
        link_names=link_names, sample_geom=s_geom, sample_link=s_link,
        sample_local=s_pos, normal_local=s_nrm, root_pos=motion.qpos[:, :3].copy(),
        geom_pos=FramePoses(poses, (T, G, 3), 0), geom_rot=FramePoses(poses, (T, G, 3, 3), 1))
