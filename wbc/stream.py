"""Live tracking of a reference stream, frame by frame, at 50 Hz in MuJoCo (the deployment loop).

    tracker = LiveTracker(DeployedPolicy.from_model(model), boxes=None)
    for frame in operator_stream:            # qpos (36,) at 50 Hz: root xyz, quat wxyz, 29 joints
        tracker.push(frame)
        if tracker.ready:
            tracker.step()                   # one control step: observation, policy, 4 x 200 Hz physics

The policy sees ten future frames (0.2 s), so the tracker buffers the stream: the robot tracks
the frame that arrived 10 frames (0.2 s) ago, the fixed look-ahead delay of the report. A step
consumes the oldest buffered frame. Observations are built with the same functions and layout
as the training env (`wbc.observations`, docs/wbc-env.md) in the deployment mode (`wbc.deploy`).
"""

from __future__ import annotations

from collections import deque

import mujoco
import numpy as np

from terrainforge.dataset import ClipRecord
from wbc.config import EnvConfig
from wbc.data import DT
from wbc.deploy import DeployedPolicy
from terrainforge.geometry import quat_to_matrix
from wbc.layout import ACTION_DIM, NUM_FUTURE_FRAMES
from wbc.observations import proprioception, reference_static, reference_window
from wbc.rewards import ANCHOR
from wbc.robot_sim import build_scene, default_joint_pose, lowest_collision_z, set_boxes

LOOKAHEAD_FRAMES = NUM_FUTURE_FRAMES          # 0.2 s at 50 Hz: the reference window's frames


class LiveTracker:
    """One simulated G1 driven by a `DeployedPolicy` from a streamed reference.

    boxes: optional (centers (K, 3), half sizes (K, 3), quats (K, 4)) terrain boxes, floor at z = 0.
    `history` keeps, per step, the robot qpos and the reference frame it tracked (for `wbc play`).
    """

    def __init__(self, policy: DeployedPolicy, boxes=None, cfg: EnvConfig | None = None):
        self.cfg = cfg = cfg or EnvConfig(randomize=False)
        self.policy = policy
        self.layout = L = build_scene(cfg.robot, cfg.num_box_slots)
        self.model, self.data = L.model, mujoco.MjData(L.model)
        self.has_boxes = boxes is not None and len(boxes[0]) > 0
        if self.has_boxes:
            set_boxes(self.model, L, *boxes)
        self.default_pose = default_joint_pose(cfg.default_pose)
        self.scale = L.gains["action_scale"]
        self.buffer: deque = deque()
        self.prev_frame: np.ndarray | None = None      # the frame before the oldest buffered one
        self.action = np.zeros(ACTION_DIM)
        # The training env's `prev_action` observation after step t is a_{t-1} (its step shifts
        # action -> prev_action before storing the new action, then observes prev_action);
        # deployment must match what the policy was trained on. Flagged for the env's owner.
        self.observed_action = np.zeros(ACTION_DIM)
        self.started = False
        self.history: list[tuple[np.ndarray, np.ndarray]] = []

    @property
    def ready(self) -> bool:
        """A step needs the frame to track and the ten after it."""
        return len(self.buffer) >= LOOKAHEAD_FRAMES + 1

    def push(self, frame) -> None:
        frame = np.asarray(frame, np.float64).reshape(36).copy()
        frame[3:7] /= np.linalg.norm(frame[3:7])
        self.buffer.append(frame)

    def _start(self) -> None:
        """Robot placed on the first buffered frame, velocities by finite differences over the
        buffered look-ahead (as the training env resets onto a clip frame)."""
        from wbc.data import MotionLibrary
        lib = MotionLibrary.from_records([ClipRecord("stream", "stream", np.stack(self.buffer), 0.0, "none")],
                                         robot=self.cfg.robot)
        m, d, L = self.model, self.data, self.layout
        mujoco.mj_resetData(m, d)
        d.qpos[:] = lib.qpos[0]
        d.qvel[:] = lib.qvel[0]
        mujoco.mj_kinematics(m, d)
        low = lowest_collision_z(m, d, L.robot_collision_geoms)
        if low < 0.0 and not self.has_boxes:     # as the env: on flat ground, never start in the floor
            d.qpos[2] -= low
        d.ctrl[L.actuator_of_joint] = self.default_pose
        mujoco.mj_forward(m, d)
        self.policy.reset(num_envs=1)
        self.action, self.observed_action = np.zeros(ACTION_DIM), np.zeros(ACTION_DIM)
        self.prev_frame = self.buffer[0]
        self.started = True

    def observation(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(prop (1, 67), prev_action (1, 29), ref (1, 440)) of the current state and buffer."""
        m, d, L = self.model, self.data, self.layout
        frames = np.stack([self.buffer[i] for i in range(LOOKAHEAD_FRAMES + 1)])          # (11, 36)
        future, before = frames[1:], frames[:-1]
        # as the env: the robot root's rotation is the anchor body's (pelvis) world matrix
        root_mat = d.xmat[L.tracked_body[ANCHOR]].reshape(1, 3, 3)
        ref = reference_window(reference_static(future, before, self.default_pose)[None], future[None, :, :3],
                               quat_to_matrix(future[:, 3:7])[None], d.qpos[None, :3], root_mat)
        acc = d.sensordata[L.torso_acc_sensor:L.torso_acc_sensor + 3]
        prop = proprioception(d.qpos[None, 3:7], d.qvel[None, 3:6], acc[None],
                              (d.qpos[L.joint_qpos] - self.default_pose)[None], d.qvel[None, L.joint_dof])
        return prop, self.observed_action[None].astype(np.float32), ref

    def step(self) -> np.ndarray:
        """One 50 Hz control step; returns the normalized action (29,)."""
        if not self.ready:
            raise RuntimeError(f"the look-ahead buffer holds {len(self.buffer)} frames; a step needs "
                               f"{LOOKAHEAD_FRAMES + 1} (the tracked frame and 0.2 s after it)")
        if not self.started:
            self._start()
        m, d, L = self.model, self.data, self.layout
        prop, prev, ref = self.observation()
        self.observed_action = self.action
        self.action = np.nan_to_num(np.asarray(self.policy.act(prop, prev, ref), np.float64)[0])
        d.ctrl[L.actuator_of_joint] = self.default_pose + self.scale * self.action
        mujoco.mj_step(m, d, nstep=self.cfg.decimation)
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_comVel(m, d)
        self.prev_frame = self.buffer.popleft()
        self.history.append((d.qpos.copy(), self.buffer[0].copy()))   # robot, the frame it now tracks
        return self.action

    @property
    def time(self) -> float:
        return len(self.history) * DT
