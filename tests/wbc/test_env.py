"""TrackingEnv: shapes, exact tracking at a noiseless reset, terrain boxes, no wrap-around,
determinism, fallen starts, mask/noise, resume state."""

from __future__ import annotations

from dataclasses import replace

import mujoco
import numpy as np
import pytest

from terrainforge.dataset import ClipRecord, Primitive
from wbc.config import EnvConfig
from wbc.data import MotionLibrary
from wbc.env import TrackingEnv
from wbc.config import REWARDS
from wbc.layout import PROP, REF_FRAME
from wbc.rewards import compute_rewards
from wbc.robot_sim import build_scene, default_joint_pose, lift_out_of_contact, lowest_collision_z, set_boxes

QUIET = EnvConfig(randomize=False, reset_pos_noise=0.0, reset_yaw_noise=0.0, reset_joint_noise=0.0,
                  fall_prob=0.0)


def standing(cid="stand", frames=200, prims=(), z=0.76):
    q = np.zeros((frames, 36), np.float32)
    q[:, 2], q[:, 3], q[:, 7:] = z, 1.0, default_joint_pose()
    return ClipRecord(cid, cid, q, 0.0, "box" if prims else "none", tuple(prims))


BIG_BOX = Primitive(center=np.array([0.0, 0.0, 0.15]), half_size=np.array([2.5, 2.5, 0.15]),
                    quat=np.array([1.0, 0, 0, 0]), category="box")


@pytest.fixture(scope="module")
def lib():
    return MotionLibrary.from_records([standing(), standing("t", 150, [BIG_BOX], z=0.76 + 0.3)])


def test_observation_shapes(lib):
    env = TrackingEnv(lib, 4, EnvConfig(), seed=0)
    for obs in (env.reset(), env.step(np.zeros((4, 29))).obs):
        assert obs.prop.shape == (4, 67) and obs.prev_action.shape == (4, 29)
        assert obs.ref.shape == (4, 440) and obs.ref_clean.shape == (4, 440)
        assert obs.critic.shape == (4, 1756)
        for a in (obs.prop, obs.prev_action, obs.ref, obs.ref_clean, obs.critic):
            assert a.dtype == np.float32 and np.isfinite(a).all()
    assert (env.num_actions, env.prop_dim, env.ref_dim, env.critic_dim) == (29, 67, 440, 1756)


def test_noiseless_reset_tracks_exactly(lib):
    env = TrackingEnv(lib, 3, QUIET, seed=0)
    env.reset()
    total, terms = compute_rewards(env._track_state(), REWARDS, np.ones(3), env.dt)
    for row in REWARDS:
        if row.sigma is not None:
            np.testing.assert_allclose(terms[row.func], 1.0, atol=1e-5, err_msg=row.func)
    obs = env.reset()
    np.testing.assert_allclose(obs.ref, obs.ref_clean)  # no noise, no mask
    np.testing.assert_allclose(obs.prop[:, PROP["joint_pos"]], 0.0, atol=1e-6)  # joints at the default pose


def test_step_info_and_reward_terms(lib):
    env = TrackingEnv(lib, 2, EnvConfig(), seed=3)
    env.reset()
    r = env.step(np.zeros((2, 29)))
    assert r.reward.shape == (2,) and r.reward.dtype == np.float32
    assert set(r.info["reward_terms"]) == {row.func for row in REWARDS}
    assert r.terminated.dtype == bool and r.truncated.dtype == bool


def test_box_from_record_stops_a_falling_robot(lib):
    layout = build_scene()
    model = layout.model
    c = lib.clips[1]
    set_boxes(model, layout, c.box_center, c.box_half_size, c.box_quat)
    data = mujoco.MjData(model)
    data.qpos[:] = lib.qpos[lib.clip_start[1]]
    mujoco.mj_kinematics(model, data)
    data.qpos[2] += 0.3 + 0.5 - lowest_collision_z(model, data, layout.robot_collision_geoms)
    mujoco.mj_kinematics(model, data)
    assert lowest_collision_z(model, data, layout.robot_collision_geoms) == pytest.approx(0.8)
    data.ctrl[layout.actuator_of_joint] = default_joint_pose()
    for seconds in (0.7, 1.3):  # landed and settled on the box top (later it may tip over, still on the box)
        mujoco.mj_step(model, data, nstep=int(round(seconds / model.opt.timestep)))
        mujoco.mj_kinematics(model, data)
        assert lowest_collision_z(model, data, layout.robot_collision_geoms) == pytest.approx(0.3, abs=0.02)
        assert data.qpos[2] > 0.3
    # and the env places the clip's boxes in its own model copies, parking the unused slots
    env = TrackingEnv(lib, 4, replace(QUIET, terrain_prob=1.0), seed=0)
    env.reset()
    for i in range(4):
        g = env.layout.box_geoms
        np.testing.assert_allclose(env.models[i].geom_pos[g[0]], c.box_center[0])
        assert (env.models[i].geom_pos[g[1:], 2] < -10).all()


def test_no_wrap_around_at_clip_end():
    short = MotionLibrary.from_records([standing("short", 30)])
    env = TrackingEnv(short, 2, replace(QUIET, episode_seconds=20.0), seed=0)
    env.reset()
    start, begun = env.frame.copy(), np.zeros(2, int)
    for k in range(1, 60):
        before = env.frame.copy()
        r = env.step(np.zeros((2, 29)))
        ended = r.truncated | r.terminated
        for i in np.where(ended)[0]:
            assert r.truncated[i] and not r.terminated[i]
            assert before[i] + 1 == 29  # ends exactly at the last frame
            assert r.info["episode"]["length"][list(r.info["done_ids"]).index(i)] == k - begun[i]
        assert np.all(np.where(ended, True, env.frame == before + 1))  # never jumps mid-episode
        assert (env.frame <= 28).all()
        begun = np.where(ended, k, begun)


def run(env, steps, seed):
    rng = np.random.default_rng(seed)
    out = [env.reset().critic]
    for _ in range(steps):
        r = env.step(rng.normal(0, 0.3, (env.num_envs, 29)))
        out += [r.obs.prop, r.obs.ref, r.obs.critic, r.reward, r.terminated]
    return out


def test_determinism(lib):
    a = run(TrackingEnv(lib, 4, EnvConfig(), seed=7, num_threads=2), 15, 0)
    b = run(TrackingEnv(lib, 4, EnvConfig(), seed=7, num_threads=1), 15, 0)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    c = run(TrackingEnv(lib, 4, EnvConfig(), seed=8), 15, 0)
    assert not all(np.array_equal(x, y) for x, y in zip(a, c))


def test_state_dict_round_trip(lib):
    env = TrackingEnv(lib, 4, EnvConfig(), seed=1)
    env.reset()
    for _ in range(5):
        env.step(np.zeros((4, 29)))
    env.sampler.update(np.array([0]), np.array([60]))
    d = env.state_dict()
    other = TrackingEnv(lib, 4, EnvConfig(), seed=99)
    other.load_state_dict(d)
    np.testing.assert_array_equal(other.sampler.failure_ema, env.sampler.failure_ema)
    assert other.rng.random() == env.rng.random()


def test_fallen_start_touches_floor_and_is_gated():
    flat = MotionLibrary.from_records([standing(frames=1000)])
    cfg = replace(QUIET, fall_prob=1.0, fall_inclination_start=1.5, recovery_seconds=0.5)
    env = TrackingEnv(flat, 4, cfg, seed=0)
    env.reset()
    assert env.fallen.all() and not env.recovered.any()
    for i in range(4):
        m, d = env.models[i], env.datas[i]
        mujoco.mj_kinematics(m, d)
        assert lowest_collision_z(m, d, env.layout.robot_collision_geoms) == pytest.approx(0.002, abs=1e-6)
        up = d.xmat[1].reshape(3, 3)[2, 2]  # pelvis z axis . world z
        assert up < np.cos(0.7)  # inclined by 0.75..1.5 rad
    r = env.step(np.zeros((4, 29)))
    assert not r.terminated.any()  # failures are suspended until the robot is up
    assert (r.info["gate"] < cfg.recovered_gate).all() and r.info["gate"].mean() < 0.5
    # the recovery deadline fails an unrecovered start
    steps = int(round(cfg.recovery_seconds / env.dt))
    for k in range(2, steps + 1):
        r = env.step(np.zeros((4, 29)))
        if k < steps:
            assert not r.terminated.any()
    assert r.terminated.all()  # none got up with zero actions: all fail at the deadline
    assert r.info["episode"]["fallen_start"].all()      # the learning criterion leaves these out


def test_fall_curriculum_grows_on_success():
    flat = MotionLibrary.from_records([standing()])
    env = TrackingEnv(flat, 2, replace(QUIET, fall_prob=1.0), seed=0)
    env.reset()
    before = env.fall_inclination
    env.recovered[:] = True
    for _ in range(40):
        env._update_fall_curriculum(np.array([0, 1]))
    assert env.fall_inclination > before


def test_mask_zeroes_root_translation_and_noise_is_bounded(lib):
    cfg = replace(EnvConfig(), mask_prob=1.0)
    env = TrackingEnv(lib, 3, cfg, seed=0)
    obs = env.step(np.zeros((3, 29))).obs if env.reset() is not None else None
    ref = obs.ref.reshape(3, -1, REF_FRAME.size)
    clean = obs.ref_clean.reshape(3, -1, REF_FRAME.size)
    np.testing.assert_array_equal(ref[:, :, REF_FRAME["root_pos"]], 0.0)
    keep = np.ones(REF_FRAME.size, bool); keep[REF_FRAME["root_pos"]] = False
    diff = np.abs(ref[:, :, keep] - clean[:, :, keep])
    assert diff.max() <= 0.05 + 1e-6 and diff.max() > 0.01


def test_scene_uses_mjlab_solver_settings():
    """mjlab's G1 tracking task: 200 Hz, implicitfast (PD damping implicit in velocity), 10 solver
    and 20 line-search iterations; elliptic cones (next test)."""
    opt = build_scene().model.opt
    assert opt.timestep == 0.005
    assert opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    assert (opt.iterations, opt.ls_iterations) == (10, 20)


def _standing_ankle_acc_sq(friction: float, steps: int = 40) -> tuple[np.ndarray, np.ndarray]:
    """A robot released at the default pose with its soles on the floor, PD targets held at that
    pose, the contacts set as the randomization sets them (`friction` on every collision geom,
    the lowest contact damping ratio, as `wbc.randomization.randomize_model` writes them). Returns, per control step, the ankle joint acceleration
    squared (the `ankle_joint_acc` reward term, rad^2/s^4) and the root height (m)."""
    from wbc.rewards import ANKLE_JOINTS
    cfg = EnvConfig()
    layout = build_scene()
    model = layout.model
    geoms = np.concatenate([layout.robot_collision_geoms, [layout.floor_geom], layout.box_geoms])
    model.geom_friction[geoms, 0] = friction
    model.geom_solref[geoms] = [0.02, cfg.contact_min_damping_ratio]
    data = mujoco.MjData(model)
    pose = default_joint_pose(cfg.default_pose)
    data.qpos[2], data.qpos[3] = 0.7, 1.0
    data.qpos[layout.joint_qpos] = pose
    lift_out_of_contact(model, data, layout.robot_geom_mask)
    data.ctrl[layout.actuator_of_joint] = pose
    acc, z = np.empty(steps), np.empty(steps)
    for t in range(steps):
        for _ in range(cfg.decimation):
            mujoco.mj_step(model, data)
        a = data.qacc[layout.joint_dof[ANKLE_JOINTS]]
        acc[t], z[t] = a @ a, data.qpos[2]
    return acc, z


def test_a_standing_foot_does_not_stick_slip_on_low_friction():
    """At the lowest randomized friction a foot standing still must not ring: with pyramidal cones
    its contacts alternated between sticking and slipping (ankle acc^2 median ~1e4 over the
    standing steps, 1e5+ on one step in ten); elliptic cones give 4-5, as friction 1.0 does. PD alone
    does not hold the robot up for long (it tips forward after ~0.9 s), so the steps compared are
    those after the landing transient (0.1 s) while the pelvis is still up."""
    low = EnvConfig().friction_dynamic[0]
    acc, z = _standing_ankle_acc_sq(low)
    assert (z[:40] > 0.70).all(), "the robot must still be standing over the compared steps"
    standing = acc[5:40]
    assert np.median(standing) < 100.0, np.median(standing)
    assert np.percentile(standing, 90) < 1000.0, np.percentile(standing, 90)
    high, _ = _standing_ankle_acc_sq(1.0)
    assert np.median(standing) < 10 * max(np.median(high[5:40]), 1.0)


def test_every_episode_end_names_its_cause(lib):
    """info["episode"]["cause"]: the failure row that fired, the clip end, an unrecovered fall."""
    from wbc.config import TerminationTerm
    strict = replace(QUIET, terminations=(TerminationTerm("anchor_height", 0.25),
                                          TerminationTerm("orientation", 0.8),
                                          TerminationTerm("ee_height", 1e-4)))
    env = TrackingEnv(MotionLibrary.from_records([standing()]), 3, strict, seed=0, num_threads=1)
    env.reset()
    r = env.step(np.zeros((3, 29)))               # the PD sag alone moves a wrist by 0.1 mm
    assert r.terminated.all() and list(r.info["episode"]["cause"]) == ["ee_height"] * 3
    assert set(env.end_causes) >= {"anchor_height", "orientation", "ee_height", "clip_end", "time_out",
                                   "recovery_timeout", "non_finite"}
    short = TrackingEnv(MotionLibrary.from_records([standing("short", 12)]), 2, QUIET, seed=0, num_threads=1)
    short.reset()
    causes = []
    for _ in range(12):
        r = short.step(np.zeros((2, 29)))
        causes += list(r.info.get("episode", {}).get("cause", []))
    assert causes and set(causes) == {"clip_end"}
    fallen = TrackingEnv(MotionLibrary.from_records([standing(frames=400)]), 2,
                         replace(QUIET, fall_prob=1.0, fall_inclination_start=1.5, recovery_seconds=0.1),
                         seed=0, num_threads=1)
    fallen.reset()
    for _ in range(5):
        r = fallen.step(np.zeros((2, 29)))
    assert list(r.info["episode"]["cause"]) == ["recovery_timeout"] * 2


def _box(center, half, links=()):
    return Primitive(center=np.asarray(center, float), half_size=np.asarray(half, float),
                     quat=np.array([1.0, 0, 0, 0]), category="box", links=tuple(links))


def test_box_pool_is_sized_from_the_data():
    """Real stairs have 10-13 treads: a clip with more primitives than the default 8 slots trains."""
    treads = [_box([1.0 + 0.3 * k, 0.0, 0.05 + 0.1 * k], [0.15, 0.5, 0.05 + 0.1 * k]) for k in range(11)]
    env = TrackingEnv(MotionLibrary.from_records([standing("stairs", 60, treads)]), 2, QUIET, seed=0,
                      num_threads=1)
    env.reset()
    assert len(env.layout.box_geoms) == 11
    for i in range(2):
        np.testing.assert_allclose(env.models[i].geom_pos[env.layout.box_geoms], [t.center for t in treads])
    env.step(np.zeros((2, 29)))


def test_terrain_reset_lifts_the_robot_out_of_the_boxes():
    """A terrain clip whose reference feet sit 2 cm inside its box (and reset noise on the joints)
    starts with no robot geom inside the box or the floor."""
    top = 0.3
    record = standing("t", 100, [BIG_BOX], z=0.76 + top - 0.02)
    env = TrackingEnv(MotionLibrary.from_records([record]), 3, replace(QUIET, reset_joint_noise=0.1),
                      seed=0, num_threads=1)
    env.reset()
    for m, d in zip(env.models, env.datas):
        mujoco.mj_collision(m, d)
        robot = env.layout.robot_geom_mask[d.contact.geom[:d.ncon]]
        world = robot[:, 0] ^ robot[:, 1]
        assert d.ncon == 0 or d.contact.dist[:d.ncon][world].min() > -1e-4


def test_links_that_made_a_primitive_may_touch_it():
    """A seat made by the pelvis and hips: their contacts with it are not undesired contacts
    (they still are with a box made by the feet)."""
    counts = {}
    for links in (("pelvis", "left_hip", "right_hip"), ("left_foot", "right_foot")):
        record = standing("seat", 60, [_box([0.0, 0.0, 0.45], [0.3, 0.3, 0.3], links)])
        env = TrackingEnv(MotionLibrary.from_records([record]), 1, QUIET, seed=0, num_threads=1)
        env.reset()
        m, d = env.models[0], env.datas[0]
        d.qpos[:] = record.qpos[0]            # pelvis and hips inside the seat box
        mujoco.mj_forward(m, d)
        env._gather_one(0)
        counts[links[0]] = int(env.buf["undesired"][0])
    assert counts["left_foot"] >= 2 and counts["pelvis"] <= counts["left_foot"] - 2, counts


def test_evaluation_rollouts_measure_falls_instead_of_ending():
    """terminate_on_failure=False (evaluation): the failure rows still report, episodes go on;
    evaluate_tracking counts every frame of its fixed-start rollouts."""
    import torch

    from wbc.config import TerminationTerm, preset
    from wbc.tracking_check import evaluate_tracking
    from wbc.model import BehaviorWorldModel
    cfg = replace(QUIET, terminate_on_failure=False,
                  terminations=(TerminationTerm("ee_height", 1e-4),))
    env = TrackingEnv(MotionLibrary.from_records([standing()]), 2, cfg, seed=0, num_threads=1)
    env.reset()
    r = env.step(np.zeros((2, 29)))
    assert r.info["terminations"]["ee_height"].all() and not r.terminated.any()
    torch.manual_seed(0)
    lib = MotionLibrary.from_records([standing(frames=40), standing("b", 30)])
    m = evaluate_tracking(BehaviorWorldModel(preset("tiny").model), lib, steps=25, starts_per_clip=2)
    assert m["frames"] == 25 + 20 + 25 + 15        # clip ends cut the later starts' rollouts
    assert 0.0 <= m["success"] <= 1.0 and 0.0 < m["mpkpe_mm"] < 2000.0


def test_observation_layout_tables_give_the_report_sizes_and_the_env_fills_them(lib):
    from wbc.layout import CRITIC, REF_DIM
    assert (PROP.size, REF_FRAME.size, REF_DIM, CRITIC.size) == (67, 44, 440, 1756)
    env = TrackingEnv(lib, 2, QUIET, seed=0, num_threads=1)
    obs = env.reset()
    np.testing.assert_array_equal(obs.critic[:, CRITIC["ref_clean"]], obs.ref_clean)
    np.testing.assert_array_equal(obs.critic[:, CRITIC["padding"]], 0.0)
    np.testing.assert_allclose(obs.prop[:, PROP["projected_gravity"]], [[0, 0, -1]] * 2, atol=1e-6)
    np.testing.assert_array_equal(obs.critic[:, CRITIC["history"]].reshape(2, 10, -1)[:, -1, :PROP.size], obs.prop)


def test_reference_controller_targets_the_next_frame_and_sags_without_gravity_compensation():
    """`reference_actions`: PD targets at the next reference frame's joints (the frame the step
    is scored against). Under mjlab's soft gains a robot holding them sags under its weight
    (knee kp 99 N m/rad against ~15 N m of load: 9 degrees in 0.2 s); the oracle that adds the
    holding torque (bias minus constraint force) / kp does not."""
    from terrainforge.motion import G1_JOINT_NAMES
    from wbc.tracking_check import FixedStarts, reference_actions
    rec = standing(frames=60)
    q = rec.qpos.copy()
    shoulder = 7 + G1_JOINT_NAMES.index("left_shoulder_pitch_joint")
    q[:, shoulder] += np.linspace(0.0, -0.5, 60)        # the left arm rises over the clip
    lib = MotionLibrary.from_records([replace(rec, qpos=q)])
    env = TrackingEnv(lib, 1, QUIET, seed=0, num_threads=1, sampler=FixedStarts([(0, 0)]))
    env.reset()
    a = reference_actions(env)
    target = env.default_pose + env.joint_offset + env.action_scale * a
    np.testing.assert_allclose(target[0], q[env.frame[0] + 1, 7:][env.layout.joint_qpos - 7], atol=1e-9)
    knees = [G1_JOINT_NAMES.index(j) for j in ("left_knee_joint", "right_knee_joint")]
    sag = {}
    for gravity in (False, True):
        env = TrackingEnv(MotionLibrary.from_records([standing(frames=60)]), 1, QUIET, seed=0, num_threads=1,
                          sampler=FixedStarts([(0, 0)]))
        env.reset()
        for _ in range(10):
            env.step(reference_actions(env, gravity_compensation=gravity))
        sag[gravity] = np.degrees(env.buf["qpos"][0, env.layout.joint_qpos[knees]] - default_joint_pose()[knees])
    assert (sag[False] > 3.0).all(), sag          # the knees bend under the robot's weight
    assert (np.abs(sag[True]) < 0.5 * sag[False]).all(), sag
