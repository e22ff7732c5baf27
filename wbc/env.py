"""Batched whole-body tracking environment for the G1 on plain MuJoCo (CPU threads).

One `MjModel` copy and one `MjData` per env (per-env domain randomization and terrain boxes are
writes into that env's model); the N envs are stepped in a thread pool (`mj_step` releases the GIL),
each worker running the whole decimation (4 x 200 Hz) for its share of envs. See docs/wbc-env.md.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import mujoco
import numpy as np

from terrainforge.geometry import quat_to_matrix
from wbc import randomization as dr
from wbc.config import EnvConfig
from wbc.data import DT, AdaptiveSampler, MotionLibrary
from wbc.layout import CRITIC, HISTORY, NUM_FUTURE_FRAMES, PROP, REF_DIM, REF_FRAME
from wbc.observations import (
    axis_angle_quat, cross, proprioception, quat_mul, quat_rotate, reference_static, reference_window, yaw_of,
    yaw_quat)
from wbc.rewards import ANCHOR, TrackState, body_position_error, compute_rewards, recovery_gate
from wbc.robot_sim import (
    FOOT_BODIES, build_scene, copy_model, default_joint_pose, lift_out_of_contact, link_bodies,
    lowest_collision_z, set_boxes)
from wbc.terminations import anchor_height_error, clip_end, failures, gravity_z_error, time_out

#: why an episode ended, besides the failure rows of the config (``info["episode"]["cause"]``)
EXTRA_END_CAUSES = ("non_finite", "recovery_timeout", "clip_end", "time_out")


@dataclass
class Observations:
    """All float32, batch first."""

    prop: np.ndarray         # (N, PROP.size = 67)
    prev_action: np.ndarray  # (N, 29)
    ref: np.ndarray          # (N, REF_DIM = 440) noisy, root translation masked per env
    ref_clean: np.ndarray    # (N, REF_DIM) no noise, no mask
    critic: np.ndarray       # (N, CRITIC.size = 1756)

    def __getitem__(self, idx) -> "Observations":
        return Observations(self.prop[idx], self.prev_action[idx], self.ref[idx],
                            self.ref_clean[idx], self.critic[idx])


@dataclass
class StepResult:
    obs: Observations
    reward: np.ndarray       # (N,) float32 = dt * sum_i w_i r_i
    terminated: np.ndarray   # (N,) bool failure
    truncated: np.ndarray    # (N,) bool time-out / clip end
    info: dict = field(default_factory=dict)


class TrackingEnv:
    num_actions = 29
    prop_dim = PROP.size
    ref_dim = REF_DIM
    critic_dim = CRITIC.size

    def __init__(self, library: MotionLibrary, num_envs: int, cfg: EnvConfig | None = None,
                 seed: int = 0, num_threads: int = 2, sampler=None):
        """`sampler` replaces the adaptive start sampler (same interface: ``sample(rng, n)``,
        ``update(...)``, ``state_dict()``); evaluation uses fixed starts (``wbc.tracking_check``)."""
        self.cfg = cfg = cfg or EnvConfig()
        self.library = library
        self.num_envs = n = int(num_envs)
        self.dt = DT
        self.rng = np.random.default_rng(seed)
        # the slot pool is sized from the data: real stairs have 10-13 treads
        self.num_box_slots = max(int(cfg.num_box_slots), int(library.max_boxes))
        self.layout = L = build_scene(cfg.robot, self.num_box_slots)
        if abs(L.model.opt.timestep * cfg.decimation - DT) > 1e-9:
            raise ValueError("timestep * decimation must equal the 0.02 s control period")
        self.models = [copy_model(L.model) for _ in range(n)]
        self.datas = [mujoco.MjData(m) for m in self.models]
        self.default_pose = default_joint_pose(cfg.default_pose)
        self.joint_offset = np.zeros((n, 29))
        self.randomization = []
        if cfg.randomize:
            for i, m in enumerate(self.models):
                drawn = dr.randomize_model(m, L, self.rng, cfg)
                self.joint_offset[i] = drawn["joint_offset"]
                self.randomization.append(drawn)
        self.friction = np.array([m.geom_friction[L.floor_geom, 0] for m in self.models], np.float32)
        self.action_scale = L.gains["action_scale"]
        mid = 0.5 * (L.joint_lower + L.joint_upper)
        half = 0.5 * (L.joint_upper - L.joint_lower) * cfg.soft_joint_limit_factor
        self.soft_lower, self.soft_upper = mid - half, mid + half
        self.sampler = sampler or AdaptiveSampler(library, cfg.terrain_prob, cfg.sampler_alpha, cfg.sampler_uniform)
        self.max_steps = int(round(cfg.episode_seconds / DT))
        self.end_causes = tuple(r.func for r in cfg.terminations) + EXTRA_END_CAUSES
        self.foot_body = np.array([L.model.body(b).id for b in FOOT_BODIES])
        self.wrench_body = np.array([L.model.body(b).id for b in dr.WRENCH_BODIES])
        self.num_threads = max(1, int(num_threads))
        self.pool = ThreadPoolExecutor(self.num_threads) if self.num_threads > 1 else None
        self.chunks = [c for c in np.array_split(np.arange(n), self.num_threads) if len(c)]
        # per-env episode state
        z = lambda *s, dt=np.float64: np.zeros((n,) + s, dt)  # noqa: E731
        self.clip, self.frame, self.episode_step = z(dt=np.int64), z(dt=np.int64), z(dt=np.int64)
        self.action, self.prev_action = z(29), z(29)
        self.history = z(HISTORY, self.prop_dim + self.num_actions, dt=np.float32)
        self.mask = z(dt=bool)
        self.mask_timer, self.push_timer, self.force_timer = z(dt=np.int64), z(dt=np.int64), z(dt=np.int64)
        self.wrench = z(len(self.wrench_body), 6)
        self.fallen, self.recovered = z(dt=bool), z(dt=bool)
        self.episode_return, self.gate = z(), np.ones(n)
        self.box_clip = np.full(n, -1)
        self.fall_inclination = cfg.fall_inclination_start
        self.fall_success_ema = 0.0
        self.started = False
        self._geom_body = L.model.geom_bodyid.copy()
        self._undesired_bodies = np.where(L.undesired_body_mask)[0]
        # box slot of each geom (-1: not a slot) and, per env, which robot bodies may touch each
        # slot: the links whose contacts made that primitive (a seat's pelvis and thighs, a
        # kneeling platform's shins, a table's hands)
        self._geom_slot = np.full(L.model.ngeom + 1, -1)
        self._geom_slot[L.box_geoms] = np.arange(len(L.box_geoms))
        self._clip_links = [self._link_mask(c) for c in library.clips]
        self._slot_links = np.zeros((n, len(L.box_geoms), L.model.nbody), bool)
        self._precompute_reference()
        self._alloc()

    #: state_dict() restores the episodes exactly (physics, buffers, timers): a resumed run continues
    resumes_episodes = True

    def _precompute_reference(self) -> None:
        """Per library frame, the state-independent parts of a reference frame
        (`wbc.observations.reference_static`) and the reference-root rotation matrix."""
        qpos = self.library.qpos
        prev = np.maximum(np.arange(len(qpos)) - 1, 0)    # a clip's first frame is never a "next" frame
        self._ref_static = reference_static(qpos, qpos[prev], self.default_pose)
        self._ref_root_mat = quat_to_matrix(qpos[:, 3:7])
        self._offs = np.arange(1, NUM_FUTURE_FRAMES + 1)[None]

    def _link_mask(self, clip) -> np.ndarray:
        """(K, nbody) bool: robot bodies allowed to touch each box slot of a clip."""
        model = self.layout.model
        mask = np.zeros((self.num_box_slots, model.nbody), bool)
        for k, links in enumerate(clip.box_links):
            for body in link_bodies(links):
                mask[k, model.body(body).id] = True
        return mask

    def _place_boxes(self, i: int, c: int) -> None:
        info = self.library.clips[c]
        set_boxes(self.models[i], self.layout, info.box_center, info.box_half_size, info.box_quat)
        self._slot_links[i] = self._clip_links[c]
        self.box_clip[i] = c

    # --- physics ------------------------------------------------------------------------------

    def _map(self, fn, ids) -> None:
        chunks = [c for c in np.array_split(np.asarray(ids), self.num_threads) if len(c)]
        if self.pool is None or len(chunks) < 2:
            for c in chunks:
                fn(c)
        else:
            list(self.pool.map(fn, chunks))

    def _physics_chunk(self, ids) -> None:
        L = self.layout
        for i in ids:
            m, d = self.models[i], self.datas[i]
            d.ctrl[L.actuator_of_joint] = self.targets[i]
            d.xfrc_applied[self.wrench_body] = self.wrench[i]
            mujoco.mj_step(m, d, nstep=self.cfg.decimation)
            # bring positions/velocities to the post-integration state (mj_step leaves them one
            # substep behind); contacts and sensors stay those of the last substep
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            mujoco.mj_comVel(m, d)
            self._gather_one(i)

    def _gather_one(self, i) -> None:
        """Copy what observations and rewards need from env i's MjData (runs in its worker)."""
        L, b = self.layout, self.buf
        d = self.datas[i]
        b["qpos"][i] = d.qpos
        b["qvel"][i] = d.qvel
        b["qacc"][i] = d.qacc
        tb = L.tracked_body
        b["xpos"][i] = d.xpos[tb]
        b["xquat"][i] = d.xquat[tb]
        b["xmat"][i] = d.xmat[tb]
        b["cvel"][i] = d.cvel[tb]
        b["com"][i] = d.subtree_com[1]
        b["acc"][i] = d.sensordata[L.torso_acc_sensor:L.torso_acc_sensor + 3]
        nc = d.ncon
        if nc:
            geoms = d.contact.geom[:nc]                                   # (nc, 2)
            bodies = self._geom_body[geoms]
            count = np.bincount(bodies.ravel(), minlength=len(L.undesired_body_mask))
            b["foot"][i] = count[self.foot_body] > 0
            # a body touching a box its own contacts made is not an undesired contact
            slot = self._geom_slot[geoms[:, ::-1]]                         # slot of the other geom
            allowed = (slot >= 0) & self._slot_links[i][np.maximum(slot, 0), bodies]
            if allowed.any():
                count = np.bincount(bodies[~allowed], minlength=len(L.undesired_body_mask))
            b["undesired"][i] = np.count_nonzero(count[self._undesired_bodies])
        else:
            b["undesired"][i] = 0
            b["foot"][i] = False

    def _alloc(self) -> None:
        n, nb = self.num_envs, len(self.layout.tracked_body)
        self.buf = {"qpos": np.zeros((n, 36)), "qvel": np.zeros((n, 35)), "qacc": np.zeros((n, 35)),
                    "xpos": np.zeros((n, nb, 3)), "xquat": np.zeros((n, nb, 4)), "xmat": np.zeros((n, nb, 9)),
                    "cvel": np.zeros((n, nb, 6)), "com": np.zeros((n, 3)), "acc": np.zeros((n, 3)),
                    "undesired": np.zeros(n, np.int64), "foot": np.zeros((n, 2), bool)}
        self.targets = np.zeros((n, 29))
        self._pending: dict = {}          # (lo, hi) -> physics futures of a group step in flight

    # --- reference ----------------------------------------------------------------------------

    def _track_state(self, ids=None) -> TrackState:
        b, lib, L = self.buf, self.library, self.layout
        sel = slice(None) if ids is None else ids
        idx = self.library.frame_index(self.clip[sel], self.frame[sel])
        rp, rq = lib.body_pos[idx], lib.body_quat[idx]
        rv, rw = lib.body_lin_vel[idx], lib.body_ang_vel[idx]
        pos, quat, cvel, qpos, qvel = b["xpos"][sel], b["xquat"][sel], b["cvel"][sel], b["qpos"][sel], b["qvel"][sel]
        ang = cvel[..., :3]
        lin = cvel[..., 3:] + cross(ang, pos - b["com"][sel][:, None])
        # re-anchor the reference to the robot anchor's x, y and yaw (z from the reference)
        dyaw = yaw_quat(yaw_of(quat[:, ANCHOR]) - yaw_of(rq[:, ANCHOR]))
        dq = np.broadcast_to(dyaw[:, None], rq.shape)
        anchor = np.concatenate([pos[:, ANCHOR, :2], rp[:, ANCHOR, 2:]], axis=-1)
        rel_pos = anchor[:, None] + quat_rotate(dq, rp - rp[:, ANCHOR:ANCHOR + 1])
        scale = self.action_scale
        return TrackState(
            body_pos=pos, body_quat=quat, body_lin_vel=lin, body_ang_vel=ang,
            ref_body_pos=rp, ref_body_quat=rq, ref_body_pos_rel=rel_pos,
            ref_body_quat_rel=quat_mul(dq, rq), ref_body_lin_vel=quat_rotate(dq, rv),
            ref_body_ang_vel=quat_rotate(dq, rw), joint_pos=qpos[:, L.joint_qpos], joint_vel=qvel[:, L.joint_dof],
            joint_acc=b["qacc"][sel][:, L.joint_dof], soft_lower=self.soft_lower, soft_upper=self.soft_upper,
            action=self.action[sel] * scale, prev_action=self.prev_action[sel] * scale,
            undesired_contacts=b["undesired"][sel], root_ang_vel=qvel[:, 3:6])

    # --- observations -------------------------------------------------------------------------

    def _prop(self, ids=None) -> np.ndarray:
        b, L = self.buf, self.layout
        sel = slice(None) if ids is None else ids
        qpos, qvel = b["qpos"][sel], b["qvel"][sel]
        default = self.default_pose + self.joint_offset[sel]
        return proprioception(qpos[:, 3:7], qvel[:, 3:6], b["acc"][sel],
                              qpos[:, L.joint_qpos] - default, qvel[:, L.joint_dof])

    def _observe(self, s: TrackState, prop: np.ndarray, noise: bool = True, ids=None) -> Observations:
        """Observations of all envs (ids None) or of `ids` (then `s` and `prop` are of those).

        Vectorized over envs: the reference window's state-independent parts come from the
        per-frame table; only the robot-relative rotation and translation are computed per step."""
        cfg, lib, b = self.cfg, self.library, self.buf
        sel = slice(None) if ids is None else ids
        clip, frame, mask = self.clip[sel], self.frame[sel], self.mask[sel]
        F, n, f = REF_FRAME, len(clip), NUM_FUTURE_FRAMES
        raw = frame[:, None] + self._offs                                   # (n, f)
        last = (lib.clip_length[clip] - 1)[:, None]
        idx = lib.clip_start[clip][:, None] + np.minimum(raw, last)
        win = self._ref_static[idx]                                          # (n, f, 44) copy
        win[..., F["root_step"]] *= (raw <= last)[..., None]                 # repeated last frame: no step
        mats = b["xmat"][sel].reshape(n, -1, 3, 3)
        root_r = mats[:, ANCHOR]                                             # anchor = root (pelvis)
        root_rt = np.swapaxes(root_r, 1, 2)
        ref_clean = reference_window(win, lib.qpos[idx, :3], self._ref_root_mat[idx], b["qpos"][sel, :3], root_r)
        ref = ref_clean.copy()
        if noise and cfg.randomize and cfg.ref_noise > 0:
            ref += dr.reference_noise(self.rng, ref.shape, cfg.ref_noise)
        ref.reshape(n, f, F.size)[mask, :, F["root_pos"]] = 0.0
        # privileged critic observation, blocks written in place
        a_pos = s.body_pos[:, ANCHOR]
        ref_rel_mats = quat_to_matrix(s.ref_body_quat_rel)
        blocks = {
            "ref_clean": ref_clean,
            "anchor_pos_diff": (s.ref_body_pos[:, ANCHOR] - a_pos)[:, None] @ root_r,
            "anchor_ori_diff": (root_rt @ quat_to_matrix(s.ref_body_quat[:, ANCHOR]))[..., :2],
            "body_pos": (s.body_pos - a_pos[:, None]) @ root_r,
            "body_ori": (root_rt[:, None] @ mats)[..., :2],
            "ref_body_pos": (s.ref_body_pos_rel - a_pos[:, None]) @ root_r,
            "ref_body_ori": (root_rt[:, None] @ ref_rel_mats)[..., :2],
            "body_lin_vel": s.body_lin_vel @ root_r, "body_ang_vel": s.body_ang_vel @ root_r,
            "root_lin_vel": b["qvel"][sel, None, :3] @ root_r,
            "history": self.history[sel],
            "mask": mask, "gate": self.gate[sel], "friction": self.friction[sel], "foot_contact": b["foot"][sel],
        }
        critic = np.zeros((n, CRITIC.size), np.float32)
        for name, block in blocks.items():
            critic[:, CRITIC[name]] = block.reshape(n, -1)
        return Observations(prop=prop, prev_action=self.prev_action[sel].astype(np.float32), ref=ref,
                            ref_clean=ref_clean, critic=critic)

    def _push_history(self, prop: np.ndarray, ids=None, shift: bool = False) -> None:
        """shift: append `prop` to the history of envs `ids` (all when None); otherwise fill the
        whole history of `ids` with it (reset)."""
        if ids is None or shift:
            sel = slice(None) if ids is None else ids
            h = self.history[sel]
            h[:, :-1] = h[:, 1:]
            h[:, -1, :self.prop_dim] = prop
            h[:, -1, self.prop_dim:] = self.prev_action[sel]
        else:
            self.history[ids, :, :self.prop_dim] = prop[:, None]
            self.history[ids, :, self.prop_dim:] = self.prev_action[ids, None]

    # --- reset --------------------------------------------------------------------------------

    def reset(self) -> Observations:
        self._reset_envs(np.arange(self.num_envs))
        self.started = True
        s = self._track_state()
        prop = self._prop()
        self._push_history(prop, np.arange(self.num_envs))
        return self._observe(s, prop)

    def _reset_envs(self, ids: np.ndarray) -> None:
        cfg, lib, L, rng = self.cfg, self.library, self.layout, self.rng
        k = len(ids)
        clip, start = self.sampler.sample(rng, k)
        self.clip[ids], self.frame[ids], self.episode_step[ids] = clip, start, 0
        fallen = (~lib.is_terrain[clip]) & (rng.random(k) < cfg.fall_prob)
        self.fallen[ids], self.recovered[ids] = fallen, ~fallen
        idx = lib.frame_index(clip, start)
        qpos = lib.qpos[idx].copy()
        qvel = lib.qvel[idx].copy()
        qpos[:, :2] += rng.uniform(-cfg.reset_pos_noise, cfg.reset_pos_noise, (k, 2))
        dyaw = yaw_quat(rng.uniform(-cfg.reset_yaw_noise, cfg.reset_yaw_noise, k))
        qpos[:, 3:7] = quat_mul(dyaw, qpos[:, 3:7])
        qvel[:, :3] = quat_rotate(dyaw, qvel[:, :3])
        qpos[:, 7:] = np.clip(qpos[:, 7:] + rng.uniform(-cfg.reset_joint_noise, cfg.reset_joint_noise, (k, 29)),
                              L.joint_lower, L.joint_upper)
        theta = rng.uniform(0.5, 1.0, k) * self.fall_inclination
        heading = rng.uniform(-np.pi, np.pi, k)
        axis = np.stack([np.cos(heading), np.sin(heading), np.zeros(k)], -1)
        tilt = axis_angle_quat(axis, theta)
        if cfg.randomize:
            self.mask[ids] = dr.root_translation_mask(rng, k, cfg.mask_prob)
            self.mask_timer[ids] = dr.interval_steps(rng, k, cfg.mask_interval, DT)
            self.push_timer[ids] = dr.interval_steps(rng, k, cfg.push_interval, DT)
            self.force_timer[ids] = dr.interval_steps(rng, k, cfg.force_interval, DT)
            self.wrench[ids] = dr.external_wrench(rng, k, cfg)
        else:
            self.mask[ids] = False
            self.wrench[ids] = 0.0
            self.mask_timer[ids] = self.push_timer[ids] = self.force_timer[ids] = 1 << 40
        for j, i in enumerate(ids):
            m, d = self.models[i], self.datas[i]
            c = clip[j]
            if self.box_clip[i] != c:
                self._place_boxes(i, c)
            mujoco.mj_resetData(m, d)
            d.qpos[:] = qpos[j]
            d.qvel[:] = qvel[j]
            if fallen[j]:
                d.qpos[3:7] = quat_mul(tilt[j], qpos[j, 3:7])
                d.qvel[:] = 0.0
            mujoco.mj_kinematics(m, d)
            low = lowest_collision_z(m, d, L.robot_collision_geoms)
            if fallen[j]:
                d.qpos[2] += 0.002 - low  # lowest collision point just touches the floor
            elif not lib.is_terrain[c] and low < 0.0:
                d.qpos[2] -= low  # joint noise must not push a foot into the floor
            elif lib.is_terrain[c]:
                lift_out_of_contact(m, d, L.robot_geom_mask)  # nor into a box or the floor
            self.targets[i] = self.default_pose + self.joint_offset[i]
            d.ctrl[L.actuator_of_joint] = self.targets[i]
            mujoco.mj_forward(m, d)
            self._gather_one(i)
        self.action[ids] = 0.0
        self.prev_action[ids] = 0.0
        self.episode_return[ids] = 0.0
        self.gate[ids] = 1.0

    # --- step ---------------------------------------------------------------------------------

    def _events(self, lo: int = 0, hi: int | None = None) -> None:
        """Timers and event draws of envs [lo, hi) (all envs by default)."""
        cfg, rng = self.cfg, self.rng
        if not cfg.randomize:
            return
        sl = slice(lo, hi)
        self.push_timer[sl] -= 1
        push = np.where(self.push_timer[sl] <= 0)[0] + lo
        if len(push):
            dv = dr.push_velocity(rng, len(push), cfg)
            for j, i in enumerate(push):
                self.datas[i].qvel[:6] += dv[j]
            self.push_timer[push] = dr.interval_steps(rng, len(push), cfg.push_interval, DT)
        self.force_timer[sl] -= 1
        force = np.where(self.force_timer[sl] <= 0)[0] + lo
        if len(force):
            self.wrench[force] = dr.external_wrench(rng, len(force), cfg)
            self.force_timer[force] = dr.interval_steps(rng, len(force), cfg.force_interval, DT)
        self.mask_timer[sl] -= 1
        mask = np.where(self.mask_timer[sl] <= 0)[0] + lo
        if len(mask):
            self.mask[mask] = dr.root_translation_mask(rng, len(mask), cfg.mask_prob)
            self.mask_timer[mask] = dr.interval_steps(rng, len(mask), cfg.mask_interval, DT)

    def step(self, actions: np.ndarray) -> StepResult:
        actions = np.asarray(actions, np.float64)
        if actions.shape != (self.num_envs, self.num_actions):
            raise ValueError(f"actions shape {actions.shape}, expected {(self.num_envs, self.num_actions)}")
        return self._step_range(actions, 0, self.num_envs)

    def step_group(self, actions: np.ndarray, lo: int, hi: int) -> StepResult:
        """Step only envs [lo, hi) (a contiguous group): `step_begin` then `step_end`."""
        self.step_begin(actions, lo, hi)
        return self.step_end(lo, hi)

    def step_begin(self, actions: np.ndarray, lo: int, hi: int) -> None:
        """Start the step of the env group [lo, hi): actions, event timers, and the physics of the
        group submitted to the worker threads (returns without waiting, so that the caller can
        compute the next group's actions meanwhile). `step_end(lo, hi)` finishes it.

        Split-batch pipelining: begin A, begin B (the policy of B runs while A's physics does),
        then `step_end(0, N)` finishes all envs in one pass (or per group: then the ends of a
        control step must come in ascending order, each env once; the sampler's per-step decay
        happens with the range that starts at env 0). Per env the same physics, observations and
        rewards as `step`; event draws happen per group, so the random stream differs from
        whole-batch `step` calls (deterministic for a fixed schedule)."""
        actions = np.asarray(actions, np.float64)
        if not 0 <= lo < hi <= self.num_envs or actions.shape != (hi - lo, self.num_actions):
            raise ValueError(f"group [{lo}, {hi}) with actions {actions.shape} does not fit {self.num_envs} envs")
        if not self.started:
            raise RuntimeError("call reset() before step()")
        if (lo, hi) in self._pending:
            raise RuntimeError(f"env group [{lo}, {hi}) already has a step in flight")
        sl = slice(lo, hi)
        self.prev_action[sl] = self.action[sl]
        self.action[sl] = np.nan_to_num(actions)
        self.targets[sl] = self.default_pose + self.joint_offset[sl] + self.action_scale * self.action[sl]
        self._events(lo, hi)
        self._pending[(lo, hi)] = self._submit(self._physics_chunk, np.arange(lo, hi))

    def step_end(self, lo: int, hi: int) -> StepResult:
        """Wait for the physics of the groups begun inside [lo, hi) (one group, or several, e.g.
        all envs); observations, rewards, terminations and resets of envs [lo, hi) in one
        vectorized pass. The result is of those envs (`info['done_ids']` local to [lo, hi))."""
        keys = [key for key in self._pending if lo <= key[0] and key[1] <= hi]
        if sum(b - a for a, b in keys) != hi - lo:
            raise RuntimeError(f"step_end({lo}, {hi}): not every env of the range has a step in flight")
        for key in keys:
            for f in self._pending.pop(key):
                f.result()
        return self._finish_range(lo, hi)

    def drain(self) -> None:
        """Wait for every group step in flight and drop it (after an error in the caller)."""
        pending, self._pending = self._pending, {}
        for futures in pending.values():
            for f in futures:
                f.exception()

    def _submit(self, fn, ids) -> list:
        chunks = [c for c in np.array_split(np.asarray(ids), self.num_threads) if len(c)]
        if self.pool is None:
            for c in chunks:
                fn(c)
            return []
        return [self.pool.submit(fn, c) for c in chunks]

    def _step_range(self, actions: np.ndarray, lo: int, hi: int) -> StepResult:
        sl = slice(lo, hi)
        if not self.started:
            raise RuntimeError("call reset() before step()")
        self.prev_action[sl] = self.action[sl]
        self.action[sl] = np.nan_to_num(actions)
        self.targets[sl] = self.default_pose + self.joint_offset[sl] + self.action_scale * self.action[sl]
        self._events(lo, hi)
        self._map(self._physics_chunk, np.arange(lo, hi))
        return self._finish_range(lo, hi)

    def _finish_range(self, lo: int, hi: int) -> StepResult:
        sl = slice(lo, hi)
        whole = lo == 0 and hi == self.num_envs
        self.frame[sl] += 1
        self.episode_step[sl] += 1
        s = self._track_state(None if whole else sl)
        cfg = self.cfg
        h_err, g_err = anchor_height_error(s), gravity_z_error(s)
        # a table without the row leaves that error out of the gate (infinite threshold)
        gate = recovery_gate(h_err, g_err, cfg.threshold("anchor_height", np.inf),
                             cfg.threshold("orientation", np.inf), cfg.gate_height_width, cfg.gate_gravity_width)
        self.gate[sl] = gate
        reward, terms = compute_rewards(s, cfg.rewards, gate, DT)
        failed, parts = failures(s, cfg.terminations)
        self.recovered[sl] |= gate > cfg.recovered_gate
        recovery_steps = int(round(cfg.recovery_seconds / DT))
        recovering = ~self.recovered[sl]
        failed = np.where(recovering, self.episode_step[sl] >= recovery_steps, failed)
        if not cfg.terminate_on_failure:
            failed = np.zeros_like(failed)
        sim_bad = ~np.isfinite(self.buf["qpos"][sl]).all(axis=1) | ~np.isfinite(reward)
        failed |= sim_bad
        reward = np.where(sim_bad, 0.0, reward).astype(np.float32)
        ended_clip = clip_end(self.frame[sl], self.library.clip_length[self.clip[sl]] - 1)
        truncated = ~failed & (time_out(self.episode_step[sl], self.max_steps) | ended_clip)
        self.episode_return[sl] += reward
        fail_ids = np.where(failed)[0] + lo
        self.sampler.update(self.clip[fail_ids], self.frame[fail_ids], decay=lo == 0)
        prop = self._prop(None if whole else sl)
        self._push_history(prop, None if whole else sl, shift=True)
        obs = self._observe(s, prop, ids=None if whole else sl)   # rows of envs that end now are their final obs
        local = np.where(failed | truncated)[0]
        done = local + lo
        info: dict = {"reward_terms": terms, "terminations": parts, "gate": gate.astype(np.float32),
                      "mpkpe": body_position_error(s)}
        if len(done):
            info["final_obs"] = obs[local]
            info["done_ids"] = local
            info["episode"] = {"return": self.episode_return[done].copy(),
                               "length": self.episode_step[done].copy(),
                               "failed": failed[local].copy(), "clip": self.clip[done].copy(),
                               "fallen_start": self.fallen[done].copy(),
                               "cause": self._end_causes(local, failed, parts, sim_bad, recovering,
                                                          ended_clip)}
            self._update_fall_curriculum(done)
            self._reset_envs(done)
            prop_new = self._prop(done)
            self._push_history(prop_new, done)
            new = self._observe(self._track_state(done), prop_new, ids=done)
            for name in ("prop", "prev_action", "ref", "ref_clean", "critic"):
                getattr(obs, name)[local] = getattr(new, name)
        return StepResult(obs=obs, reward=reward, terminated=failed, truncated=truncated, info=info)

    def _end_causes(self, local, failed, parts, sim_bad, recovering, ended_clip) -> np.ndarray:
        """Why each ending episode ended (one of `end_causes`): a non-finite state, an unrecovered
        fallen start, the first failure row that fired (in table order), the clip's end, time-out."""
        cause = np.where(ended_clip[local], "clip_end", "time_out").astype(object)
        fail, rec = failed[local], recovering[local]
        for name in reversed(list(parts)):
            cause[fail & ~rec & parts[name][local]] = name
        cause[fail & rec] = "recovery_timeout"
        cause[sim_bad[local]] = "non_finite"
        return cause.astype(str)

    def _update_fall_curriculum(self, done: np.ndarray) -> None:
        cfg = self.cfg
        for i in done[self.fallen[done]]:
            self.fall_success_ema = 0.95 * self.fall_success_ema + 0.05 * float(self.recovered[i])
            if self.fall_success_ema > cfg.fall_curriculum_success:
                self.fall_inclination = min(cfg.fall_inclination_max, self.fall_inclination + cfg.fall_curriculum_step)
                self.fall_success_ema = 0.5 * cfg.fall_curriculum_success

    # --- resume -------------------------------------------------------------------------------

    #: per-env episode arrays saved by state_dict()
    EPISODE_STATE = ("clip", "frame", "episode_step", "action", "prev_action", "history", "mask",
                     "mask_timer", "push_timer", "force_timer", "wrench", "fallen", "recovered",
                     "episode_return", "gate", "box_clip")
    #: MuJoCo state saved per env: time, qpos, qvel, act, warm start, ctrl, applied forces, ...
    PHYSICS_STATE = mujoco.mjtState.mjSTATE_INTEGRATION

    def state_dict(self) -> dict:
        """Everything needed to continue the episodes exactly: sampler, RNG, fall curriculum, the
        per-env episode arrays and each env's full MuJoCo integration state."""
        spec = self.PHYSICS_STATE
        physics = np.empty((self.num_envs, mujoco.mj_stateSize(self.layout.model, spec)))
        for i, (m, d) in enumerate(zip(self.models, self.datas)):
            mujoco.mj_getState(m, d, physics[i], spec)
        return {"sampler": self.sampler.state_dict(), "rng": self.rng.bit_generator.state,
                "fall_inclination": self.fall_inclination, "fall_success_ema": self.fall_success_ema,
                "started": self.started, "num_envs": self.num_envs,
                "episode": {k: np.array(getattr(self, k)) for k in self.EPISODE_STATE},
                "physics": physics, "physics_spec": int(spec),
                "joint_offset": self.joint_offset.copy(), "friction": self.friction.copy(),
                "model": {k: np.stack([getattr(m, k) for m in self.models]) for k in self.RANDOMIZED_FIELDS}}

    #: model fields written by the startup randomization (restored when another seed built this env)
    RANDOMIZED_FIELDS = ("geom_friction", "geom_solref", "body_mass", "body_inertia", "body_ipos")

    def load_state_dict(self, d: dict) -> None:
        self.sampler.load_state_dict(d["sampler"])
        self.rng.bit_generator.state = d["rng"]
        self.fall_inclination = float(d["fall_inclination"])
        self.fall_success_ema = float(d["fall_success_ema"])
        if "episode" not in d:          # older state dicts: sampler and RNG only
            return
        if int(d["num_envs"]) != self.num_envs:
            raise ValueError(f"env state has {d['num_envs']} envs, this env {self.num_envs}")
        # startup randomization is drawn from the seed at construction; an env built with another
        # seed takes the saved one over (model fields, joint offsets, friction observation)
        if not all(np.array_equal(d["model"][k], np.stack([getattr(m, k) for m in self.models]))
                   for k in self.RANDOMIZED_FIELDS) or not np.array_equal(d["joint_offset"], self.joint_offset):
            for i, m in enumerate(self.models):
                for k in self.RANDOMIZED_FIELDS:
                    getattr(m, k)[...] = d["model"][k][i]
                mujoco.mj_setConst(m, mujoco.MjData(m))
            self.joint_offset[...] = d["joint_offset"]
            self.friction[...] = d["friction"]
        for k in self.EPISODE_STATE:
            getattr(self, k)[...] = d["episode"][k]
        spec = mujoco.mjtState(int(d["physics_spec"]))
        for i, (m, dat) in enumerate(zip(self.models, self.datas)):
            c = int(self.box_clip[i])
            if c >= 0:
                self._place_boxes(i, c)
            mujoco.mj_setState(m, dat, np.asarray(d["physics"][i], np.float64), spec)
        self.started = bool(d["started"])

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown()
            self.pool = None
