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

from wbc import randomization as dr
from wbc.config import EnvConfig
from wbc.data import DT, AdaptiveSampler, MotionLibrary
from wbc.observations import (
    axis_angle_quat, body_poses_in_frame, cross, critic_observation, proprioception, quat_mul,
    quat_rotate, quat_rotate_inv, quat_to_6d, quat_conj, reference_window, yaw_of, yaw_quat)
from wbc.rewards import ANCHOR, TrackState, compute_rewards, recovery_gate
from wbc.robot_sim import (
    FOOT_BODIES, build_scene, copy_model, default_joint_pose, lowest_collision_z, set_boxes)
from wbc.terminations import anchor_height_error, clip_end, failures, gravity_z_error, time_out

HISTORY = 10


@dataclass
class Observations:
    """All float32, batch first."""

    prop: np.ndarray         # (N, 67)
    prev_action: np.ndarray  # (N, 29)
    ref: np.ndarray          # (N, 440) noisy, root translation masked per env
    ref_clean: np.ndarray    # (N, 440) no noise, no mask
    critic: np.ndarray       # (N, 1756)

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
    prop_dim = 67
    ref_dim = 440
    critic_dim = 1756

    def __init__(self, library: MotionLibrary, num_envs: int, cfg: EnvConfig | None = None,
                 seed: int = 0, num_threads: int = 2):
        self.cfg = cfg = cfg or EnvConfig()
        self.library = library
        self.num_envs = n = int(num_envs)
        self.dt = DT
        self.rng = np.random.default_rng(seed)
        if library.max_boxes > cfg.num_box_slots:
            raise ValueError(f"a clip has {library.max_boxes} primitives, more than num_box_slots={cfg.num_box_slots}")
        self.layout = L = build_scene(cfg.robot, cfg.num_box_slots)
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
        self.sampler = AdaptiveSampler(library, cfg.terrain_prob, cfg.sampler_alpha, cfg.sampler_uniform)
        self.max_steps = int(round(cfg.episode_seconds / DT))
        self.reward_table = tuple(tuple(r) for r in cfg.rewards)
        self.thresholds = dict(cfg.termination_thresholds)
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
        self.buf = {}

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
        L, b = self.layout, self.buf
        m, d = self.models[i], self.datas[i]
        b["qpos"][i] = d.qpos
        b["qvel"][i] = d.qvel
        b["qacc"][i] = d.qacc
        b["xpos"][i] = d.xpos[L.tracked_body]
        b["xquat"][i] = d.xquat[L.tracked_body]
        b["cvel"][i] = d.cvel[L.tracked_body]
        b["com"][i] = d.subtree_com[1]
        b["acc"][i] = d.sensordata[L.torso_acc_sensor:L.torso_acc_sensor + 3]
        nc = d.ncon
        if nc:
            bodies = m.geom_bodyid[d.contact.geom[:nc]]
            b["undesired"][i] = len(np.unique(bodies[L.undesired_body_mask[bodies]]))
            b["foot"][i] = [np.any(bodies == fb) for fb in self.foot_body]
        else:
            b["undesired"][i] = 0
            b["foot"][i] = False

    def _alloc(self) -> None:
        n, nb = self.num_envs, len(self.layout.tracked_body)
        self.buf = {"qpos": np.zeros((n, 36)), "qvel": np.zeros((n, 35)), "qacc": np.zeros((n, 35)),
                    "xpos": np.zeros((n, nb, 3)), "xquat": np.zeros((n, nb, 4)),
                    "cvel": np.zeros((n, nb, 6)), "com": np.zeros((n, 3)), "acc": np.zeros((n, 3)),
                    "undesired": np.zeros(n, np.int64), "foot": np.zeros((n, 2), bool)}
        self.targets = np.zeros((n, 29))

    # --- reference ----------------------------------------------------------------------------

    def _ref_at(self, offset: int):
        idx = self.library.frame_index(self.clip, self.frame + offset)
        lib = self.library
        return idx, lib.body_pos[idx], lib.body_quat[idx]

    def _track_state(self) -> TrackState:
        b, lib, L = self.buf, self.library, self.layout
        idx = self.library.frame_index(self.clip, self.frame)
        rp, rq = lib.body_pos[idx], lib.body_quat[idx]
        rv, rw = lib.body_lin_vel[idx], lib.body_ang_vel[idx]
        pos, quat = b["xpos"], b["xquat"]
        ang = b["cvel"][..., :3]
        lin = b["cvel"][..., 3:] + cross(ang, pos - b["com"][:, None])
        # re-anchor the reference to the robot anchor's x, y and yaw (z from the reference)
        dyaw = yaw_quat(yaw_of(quat[:, ANCHOR]) - yaw_of(rq[:, ANCHOR]))
        dq = np.broadcast_to(dyaw[:, None], rq.shape)
        anchor = np.concatenate([pos[:, ANCHOR, :2], rp[:, ANCHOR, 2:]], axis=-1)
        rel_pos = anchor[:, None] + quat_rotate(dq, rp - rp[:, ANCHOR:ANCHOR + 1])
        jq = b["qpos"][:, L.joint_qpos]
        return TrackState(
            body_pos=pos, body_quat=quat, body_lin_vel=lin, body_ang_vel=ang,
            ref_body_pos=rp, ref_body_quat=rq, ref_body_pos_rel=rel_pos,
            ref_body_quat_rel=quat_mul(dq, rq), ref_body_lin_vel=quat_rotate(dq, rv),
            ref_body_ang_vel=quat_rotate(dq, rw), joint_pos=jq, joint_vel=b["qvel"][:, L.joint_dof],
            joint_acc=b["qacc"][:, L.joint_dof], soft_lower=self.soft_lower, soft_upper=self.soft_upper,
            action=self.action, prev_action=self.prev_action,
            undesired_contacts=b["undesired"], root_ang_vel=b["qvel"][:, 3:6])

    # --- observations -------------------------------------------------------------------------

    def _prop(self) -> np.ndarray:
        b, L = self.buf, self.layout
        default = self.default_pose + self.joint_offset
        return proprioception(b["qpos"][:, 3:7], b["qvel"][:, 3:6], b["acc"],
                              b["qpos"][:, L.joint_qpos] - default, b["qvel"][:, L.joint_dof])

    def _observe(self, s: TrackState, prop: np.ndarray, noise: bool = True) -> Observations:
        cfg, lib, b = self.cfg, self.library, self.buf
        f = cfg.num_future_frames
        offs = np.arange(1, f + 1)
        idx = lib.frame_index(self.clip[:, None], self.frame[:, None] + offs[None])
        prev = lib.frame_index(self.clip[:, None], self.frame[:, None] + offs[None] - 1)
        root_pos, root_quat = b["qpos"][:, :3], b["qpos"][:, 3:7]
        args = (lib.qpos[idx, 7:] - self.default_pose, lib.qpos[idx, :3], lib.qpos[idx, 3:7],
                lib.qpos[prev, :3], lib.qpos[prev, 3:7], root_pos, root_quat)
        ref_clean = reference_window(*args)
        ref = reference_window(*args, mask=self.mask)
        if noise and cfg.randomize and cfg.ref_noise > 0:
            ref = ref + dr.reference_noise(self.rng, ref.shape, cfg.ref_noise)
            ref.reshape(self.num_envs, f, 44)[:, :, 38:41] *= ~self.mask[:, None, None]
        # privileged critic observation
        a_pos, a_quat = s.body_pos[:, ANCHOR], s.body_quat[:, ANCHOR]
        rob_p, rob_r = body_poses_in_frame(s.body_pos, s.body_quat, a_pos, a_quat)
        ref_p, ref_r = body_poses_in_frame(s.ref_body_pos_rel, s.ref_body_quat_rel, a_pos, a_quat)
        aq = np.broadcast_to(a_quat[:, None], s.body_lin_vel.shape[:-1] + (4,))
        critic = critic_observation([
            ref_clean,
            quat_rotate_inv(a_quat, s.ref_body_pos[:, ANCHOR] - a_pos),
            quat_to_6d(quat_mul(quat_conj(a_quat), s.ref_body_quat[:, ANCHOR])),
            rob_p, rob_r, ref_p, ref_r,
            quat_rotate_inv(aq, s.body_lin_vel), quat_rotate_inv(aq, s.body_ang_vel),
            quat_rotate_inv(root_quat, b["qvel"][:, :3]),
            self.history,
            np.stack([self.mask.astype(np.float32), self.gate, self.friction,
                      b["foot"][:, 0], b["foot"][:, 1]], axis=-1),
        ], self.critic_dim)
        return Observations(prop=prop, prev_action=self.prev_action.astype(np.float32), ref=ref.astype(np.float32),
                            ref_clean=ref_clean, critic=critic)

    def _push_history(self, prop: np.ndarray, ids=None) -> None:
        frame = np.concatenate([prop, self.prev_action.astype(np.float32)], axis=-1)
        if ids is None:
            self.history = np.roll(self.history, -1, axis=1)
            self.history[:, -1] = frame
        else:
            self.history[ids] = frame[ids, None]

    # --- reset --------------------------------------------------------------------------------

    def reset(self) -> Observations:
        self._alloc()
        self._reset_envs(np.arange(self.num_envs))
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
                info = lib.clips[c]
                set_boxes(m, L, info.box_center, info.box_half_size, info.box_quat)
                self.box_clip[i] = c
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
            self.targets[i] = self.default_pose + self.joint_offset[i]
            d.ctrl[L.actuator_of_joint] = self.targets[i]
            mujoco.mj_forward(m, d)
            self._gather_one(i)
        self.action[ids] = 0.0
        self.prev_action[ids] = 0.0
        self.episode_return[ids] = 0.0
        self.gate[ids] = 1.0

    # --- step ---------------------------------------------------------------------------------

    def _events(self) -> None:
        cfg, rng = self.cfg, self.rng
        if not cfg.randomize:
            return
        self.push_timer -= 1
        push = np.where(self.push_timer <= 0)[0]
        if len(push):
            dv = dr.push_velocity(rng, len(push), cfg)
            for j, i in enumerate(push):
                self.datas[i].qvel[:6] += dv[j]
            self.push_timer[push] = dr.interval_steps(rng, len(push), cfg.push_interval, DT)
        self.force_timer -= 1
        force = np.where(self.force_timer <= 0)[0]
        if len(force):
            self.wrench[force] = dr.external_wrench(rng, len(force), cfg)
            self.force_timer[force] = dr.interval_steps(rng, len(force), cfg.force_interval, DT)
        self.mask_timer -= 1
        mask = np.where(self.mask_timer <= 0)[0]
        if len(mask):
            self.mask[mask] = dr.root_translation_mask(rng, len(mask), cfg.mask_prob)
            self.mask_timer[mask] = dr.interval_steps(rng, len(mask), cfg.mask_interval, DT)

    def step(self, actions: np.ndarray) -> StepResult:
        actions = np.asarray(actions, np.float64)
        if actions.shape != (self.num_envs, self.num_actions):
            raise ValueError(f"actions shape {actions.shape}, expected {(self.num_envs, self.num_actions)}")
        if not self.buf:
            raise RuntimeError("call reset() before step()")
        self.prev_action, self.action = self.action, np.nan_to_num(actions)
        self.targets = self.default_pose + self.joint_offset + self.action_scale * self.action
        self._events()
        self._map(self._physics_chunk, np.arange(self.num_envs))
        self.frame += 1
        self.episode_step += 1
        s = self._track_state()
        h_err, g_err = anchor_height_error(s), gravity_z_error(s)
        self.gate = recovery_gate(h_err, g_err, self.thresholds.get("anchor_height", 0.25),
                                  self.thresholds.get("orientation", 0.8))
        reward, terms = compute_rewards(s, self.reward_table, tuple(self.cfg.gated_rewards), self.gate, DT)
        failed, parts = failures(s, self.thresholds)
        self.recovered |= self.gate > self.cfg.recovered_gate
        recovery_steps = int(round(self.cfg.recovery_seconds / DT))
        failed = np.where(self.recovered, failed, self.episode_step >= recovery_steps)
        sim_bad = ~np.isfinite(self.buf["qpos"]).all(axis=1) | ~np.isfinite(reward)
        failed |= sim_bad
        reward = np.where(sim_bad, 0.0, reward).astype(np.float32)
        truncated = ~failed & (time_out(self.episode_step, self.max_steps) |
                               clip_end(self.frame, self.library.clip_length[self.clip] - 1))
        self.episode_return += reward
        fail_ids = np.where(failed)[0]
        self.sampler.update(self.clip[fail_ids], self.frame[fail_ids])
        prop = self._prop()
        self._push_history(prop)
        done = np.where(failed | truncated)[0]
        info: dict = {"reward_terms": terms, "terminations": parts, "gate": self.gate.astype(np.float32).copy()}
        if len(done):
            info["final_obs"] = self._observe(s, prop)[done]
            info["done_ids"] = done
            info["episode"] = {"return": self.episode_return[done].copy(),
                               "length": self.episode_step[done].copy(),
                               "failed": failed[done].copy(), "clip": self.clip[done].copy()}
            self._update_fall_curriculum(done)
            self._reset_envs(done)
            s = self._track_state()
            prop = self._prop()
            self._push_history(prop, done)
        obs = self._observe(s, prop)
        return StepResult(obs=obs, reward=reward, terminated=failed, truncated=truncated, info=info)

    def _update_fall_curriculum(self, done: np.ndarray) -> None:
        cfg = self.cfg
        for i in done[self.fallen[done]]:
            self.fall_success_ema = 0.95 * self.fall_success_ema + 0.05 * float(self.recovered[i])
            if self.fall_success_ema > cfg.fall_curriculum_success:
                self.fall_inclination = min(cfg.fall_inclination_max, self.fall_inclination + cfg.fall_curriculum_step)
                self.fall_success_ema = 0.5 * cfg.fall_curriculum_success

    # --- resume -------------------------------------------------------------------------------

    def state_dict(self) -> dict:
        return {"sampler": self.sampler.state_dict(), "rng": self.rng.bit_generator.state,
                "fall_inclination": self.fall_inclination, "fall_success_ema": self.fall_success_ema}

    def load_state_dict(self, d: dict) -> None:
        self.sampler.load_state_dict(d["sampler"])
        self.rng.bit_generator.state = d["rng"]
        self.fall_inclination = float(d["fall_inclination"])
        self.fall_success_ema = float(d["fall_success_ema"])

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown()
            self.pool = None
