"""Configuration dataclasses for wbc.

Each part of the system owns one frozen dataclass of named parameters with documented defaults
(scikit-learn style): change one by passing it by name, e.g. ``PPOConfig(num_epochs=3)``.

The trainer's part (``ModelConfig``, ``PPOConfig``, ``TrainConfig`` and ``PRESETS``) lives in the
first section; the environment's part (``EnvConfig``) lives in its own section below.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace

from wbc.layout import ACTION_DIM, CRITIC, PROP, REF_DIM

# ---------------------------------------------------------------------------------------------
# Trainer part: model, PPO, training loop, presets
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ModelConfig:
    """Behaviour world model (policy) and critic sizes.

    Parameters
    ----------
    prop_dim, action_dim, ref_dim, critic_dim : int
        Interface sizes (67, 29, 440, 1756, from the tables in ``wbc.layout``): proprioception,
        action, reference window, privileged critic observation.
    latent_dim : int, default 64
        Size of the continuous behaviour command z.
    fsq_levels : int, default 32
        Quantization levels per latent dimension on the training-only FSQ branch.
    encoder_hidden, decoder_hidden : tuple of int
        Hidden widths of the reference encoder (440 -> z) and decoder (z -> 440) MLPs.
    width : int, default 256
        Transformer model width (the 160-d core input is projected to this).
    num_layers : int, default 6
        Causal Transformer layers.
    num_heads : int, default 4
        Attention heads per layer.
    window : int, default 32
        Frames each layer attends over (the current frame and the 31 before it); the effective
        receptive field is ``num_layers * (window - 1) + 1`` frames.
    ffn_ratio : int, default 4
        Feed-forward hidden width = ``ffn_ratio * width``.
    rope_base : float, default 10000.0
        Rotary embedding base.
    gmm_components : int, default 4
        Components of the diagonal GMM over the next latent.
    gmm_log_sigma_range : (float, float), default (-5.0, 2.0)
        Clamp of predicted GMM log sigmas.
    critic_hidden : tuple of int, default (512, 256, 128)
        Hidden widths of the critic MLP.
    mlp_hidden : tuple of int, default (512, 256, 128)
        Hidden widths of the plain MLP actor (``TrainConfig.model_type = "mlp"``, the report's
        "w/o BWM" ablation, `wbc.mlp_policy`); unused by the behaviour world model.
    init_noise_std : float, default 1.0
        Initial action standard deviation (learned, state independent).
    normalize_observations : bool, default True
        Running mean/std normalization of every observation input (rsl_rl's empirical
        normalization); statistics are updated during collection and saved with the model.
    """

    prop_dim: int = PROP.size
    action_dim: int = ACTION_DIM
    ref_dim: int = REF_DIM
    critic_dim: int = CRITIC.size
    latent_dim: int = 64
    fsq_levels: int = 32
    encoder_hidden: tuple[int, ...] = (512, 256)
    decoder_hidden: tuple[int, ...] = (256, 512)
    width: int = 256
    num_layers: int = 6
    num_heads: int = 4
    window: int = 32
    ffn_ratio: int = 4
    rope_base: float = 10000.0
    gmm_components: int = 4
    gmm_log_sigma_range: tuple[float, float] = (-5.0, 2.0)
    critic_hidden: tuple[int, ...] = (512, 256, 128)
    mlp_hidden: tuple[int, ...] = (512, 256, 128)
    init_noise_std: float = 1.0
    normalize_observations: bool = True


@dataclass(frozen=True)
class PPOConfig:
    """PPO with sequence recomputation (rsl_rl defaults where they exist).

    Parameters
    ----------
    num_steps : int, default 24
        Steps per env per iteration (rollout segment length).
    num_epochs : int, default 5
        Passes over each rollout.
    num_minibatches : int, default 4
        Minibatches per epoch; the rollout is split by env, never by time.
    gamma, lam : float, default 0.99, 0.95
        Discount and GAE lambda.
    clip_param : float, default 0.2
        Surrogate and value clipping range.
    value_loss_coef : float, default 1.0
    entropy_coef : float, default 0.005
    learning_rate : float, default 1e-3
        Initial learning rate (Adam); adapted on KL when ``schedule == "adaptive"``.
    schedule : {"adaptive", "fixed"}, default "adaptive"
        Adaptive: once per update, LR /= ``lr_factor`` when the update's KL (mean over the last
        epoch's minibatches, measured before each step, against the rollout policy) exceeds
        2 * desired, LR *= ``lr_factor`` when it is below desired / 2. rsl_rl adapts before every
        minibatch step instead; the KL to the rollout policy only grows within an update, so there
        the rate climbed x1.5 per step while KL < 0.005, overshot and then fell to ``lr_min`` for
        the rest of every update (measured: at 1e-5 from the 13th of 20 steps of the first update
        on, KL 0.03, clip fraction 0.46).
    desired_kl : float, default 0.01
    kl_stop_factor : float, default 4.0
        Adaptive schedule: the update's remaining minibatch steps are skipped once a minibatch's
        KL exceeds ``kl_stop_factor * desired_kl`` (a guard while the rate is still too high;
        0 disables it).
    lr_factor : float, default 1.5
    lr_min, lr_max : float, default 1e-5, 1e-2
    max_grad_norm : float, default 1.0
    std_learning_rate : float, default 1e-3
        Fixed Adam rate of the action log-std (0: follow the KL-adapted rate). Adam moves a
        parameter by about its rate per step, and the KL schedule sets the rate from the
        network's sensitivity (it falls to ~1e-5 within every update and averages ~1.5e-4),
        which capped the log-std at ~0.003 per iteration; the log-std's own KL cost is
        analytic (~delta^2 per dimension) and is still measured by the schedule.
    normalize_advantages : bool, default True
    recon_coef, cycle_coef, state_coef, behavior_coef : float
        Auxiliary loss weights from the report: 0.01, 1.0, 0.02, 0.01 (the state loss is the
        squared norm over the 67 dimensions, as in the report's objective).
    """

    num_steps: int = 24
    num_epochs: int = 5
    num_minibatches: int = 4
    gamma: float = 0.99
    lam: float = 0.95
    clip_param: float = 0.2
    value_loss_coef: float = 1.0
    entropy_coef: float = 0.005
    learning_rate: float = 1e-3
    schedule: str = "adaptive"
    desired_kl: float = 0.01
    kl_stop_factor: float = 4.0
    lr_factor: float = 1.5
    lr_min: float = 1e-5
    lr_max: float = 1e-2
    max_grad_norm: float = 1.0
    std_learning_rate: float = 1e-3
    normalize_advantages: bool = True
    recon_coef: float = 0.01
    cycle_coef: float = 1.0
    state_coef: float = 0.02
    behavior_coef: float = 0.01


@dataclass(frozen=True)
class TrainConfig:
    """Training run.

    Parameters
    ----------
    num_envs : int, default 64
    iterations : int, default 1000
        Total PPO iterations of the run (``--resume`` continues up to this total).
    seed : int, default 0
    num_threads : int, default 2
        Torch intra-op threads and env physics threads.
    save_every : int, default 50
        Checkpoint every this many iterations (and always at the end).
    env_groups : int, default 1
        Split-batch pipelining of collection: the envs are cut into this many contiguous groups
        and one group's policy step runs while another group's env step (physics, observations,
        rewards) runs in a worker thread (envs with `step_group`; 1 = whole-batch steps).
    collect_torch_threads : int, default 1
        Torch intra-op threads during collection (the update uses `num_threads`). One thread:
        the batched policy step is small, and a second OpenMP thread spin-waits on the cores
        the physics threads need (collection fell 2-10x under load with 2).
    update_torch_threads : int, default 1
        Torch intra-op threads of the PPO update (0: `num_threads`). Measured on the shared
        2-core machine, tiny preset, 64 envs: 2 threads 0.32 s per update when the machine is
        quiet, but 2-11 s when other jobs load it (OpenMP threads spinning on oversubscribed
        cores); 1 thread 0.42-0.47 s under the same load.
    device : {"cpu", "cuda"}, default "cpu"
        Where the model update runs; collection (CPU MuJoCo and the batched policy step) stays on
        the CPU. "cuda" without a GPU falls back to the CPU with a one-line note.
    model_type : {"bwm", "mlp"}, default "bwm"
        The policy network: the behaviour world model, or the plain MLP actor of the report's
        "w/o BWM" ablation (`wbc.mlp_policy`, same observations, PPO recipe and critic).
    no_terrain : bool, default False
        Train only on clips without primitives (the report's "without terrain data" policy).
    model, ppo, env : ModelConfig, PPOConfig, EnvConfig
        The run's ``config.json`` records all three (the env's reward and termination tables too).
    """

    num_envs: int = 64
    iterations: int = 1000
    seed: int = 0
    num_threads: int = 2
    save_every: int = 50
    env_groups: int = 1
    collect_torch_threads: int = 1
    update_torch_threads: int = 1
    device: str = "cpu"
    model_type: str = "bwm"
    no_terrain: bool = False
    model: ModelConfig = field(default_factory=ModelConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    env: "EnvConfig" = field(default_factory=lambda: EnvConfig())

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        d = dict(d)
        model = ModelConfig(**_tuples(ModelConfig, d.pop("model", {})))
        ppo = PPOConfig(**_tuples(PPOConfig, d.pop("ppo", {})))
        env = EnvConfig.from_dict(d.pop("env", {}))
        known = {f.name for f in fields(cls)}
        return cls(model=model, ppo=ppo, env=env, **{k: v for k, v in d.items() if k in known})


def _tuples(cls, d: dict) -> dict:
    """Lists read back from a checkpoint become tuples again; unknown keys are dropped."""
    known = {f.name for f in fields(cls)}
    return {k: tuple(v) if isinstance(v, list) else v for k, v in d.items() if k in known}


#: Model presets. ``paper`` is the report's size (~4.9M policy parameters); ``tiny`` is for CPU tests.
PRESETS: dict[str, ModelConfig] = {
    "paper": ModelConfig(),
    "small": ModelConfig(width=128, num_layers=4, num_heads=4, encoder_hidden=(256, 128),
                         decoder_hidden=(128, 256), critic_hidden=(256, 128), mlp_hidden=(256, 128)),
    "tiny": ModelConfig(width=64, num_layers=2, num_heads=2, window=8, ffn_ratio=2,
                        encoder_hidden=(64,), decoder_hidden=(64,), critic_hidden=(64, 64), mlp_hidden=(64, 64)),
}


def preset(name: str, **train_overrides) -> TrainConfig:
    """A `TrainConfig` with the named model preset; keyword arguments override TrainConfig fields."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    return replace(TrainConfig(model=PRESETS[name]), **train_overrides)


def parse_overrides(pairs, cls) -> dict:
    """``["FIELD=VALUE", ...]`` -> {field: value} for the dataclass `cls` (e.g. ``PPOConfig``),
    each value converted to the type of the field's default (bool: true/false/1/0). Raises
    ValueError naming the pair for an unknown field or a value of the wrong type."""
    defaults = {f.name: getattr(cls(), f.name) for f in fields(cls)}
    out = {}
    for pair in pairs or ():
        name, sep, text = str(pair).partition("=")
        name = name.strip()
        if not sep or name not in defaults:
            raise ValueError(f"{pair!r}: expected FIELD=VALUE with FIELD one of {cls.__name__}'s "
                             f"fields ({', '.join(defaults)})")
        kind = type(defaults[name])
        try:
            if kind is bool:
                if text.strip().lower() not in ("true", "false", "1", "0"):
                    raise ValueError(text)
                value = text.strip().lower() in ("true", "1")
            else:
                value = kind(text)
        except ValueError:
            raise ValueError(f"{pair!r}: {name} takes {kind.__name__} values, not {text!r}") from None
        out[name] = value
    return out


# ---------------------------------------------------------------------------------------------
# Environment part (EnvConfig) goes below this line; owned by the environment.
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RewardTerm:
    """One reward row (mjlab style): ``weight * func(state[, sigma])``, times the recovery gate
    when ``gated``; ``func`` names a function of ``wbc.rewards.REGISTRY``. Tracking terms have a
    kernel width ``sigma`` (their value is ``exp(-e^2 / sigma^2)``); penalties have None."""

    func: str
    weight: float
    sigma: float | None = None
    gated: bool = False


@dataclass(frozen=True)
class TerminationTerm:
    """One failure-termination row: ``func`` (a name of ``wbc.terminations.FAILURES``) fires when
    its error exceeds ``threshold``. The recovery gate reads its thresholds from these rows."""

    func: str
    threshold: float


#: The report's reward table. The gate multiplies the precise tracking terms and the contact
#: penalty; the anchor terms stay ungated and lead a fallen robot back up.
REWARDS: tuple[RewardTerm, ...] = (
    RewardTerm("anchor_pos", 1.0, 0.30),
    RewardTerm("anchor_ori", 0.5, 0.40),
    RewardTerm("body_pos", 1.0, 0.30, gated=True),
    RewardTerm("body_ori", 1.0, 0.40, gated=True),
    RewardTerm("body_lin_vel", 1.0, 1.00, gated=True),
    RewardTerm("body_ang_vel", 1.0, 3.14, gated=True),
    RewardTerm("local_head_wrist_pos", 2.0, 0.10, gated=True),
    RewardTerm("local_wrist_ori", 2.0, 0.30, gated=True),
    RewardTerm("local_feet_pos", 1.0, 0.15, gated=True),
    RewardTerm("action_rate", -1e-1),
    RewardTerm("joint_limit", -10.0),
    RewardTerm("undesired_contacts", -1e-1, gated=True),
    RewardTerm("anti_shake_ang_vel", -5e-3),
    RewardTerm("ankle_joint_acc", -2.5e-6),
)

#: BeyondMimic's failure terminations (metres, projected-gravity units, metres).
TERMINATIONS: tuple[TerminationTerm, ...] = (
    TerminationTerm("anchor_height", 0.25),
    TerminationTerm("orientation", 0.8),
    TerminationTerm("ee_height", 0.25),
)


@dataclass(frozen=True)
class EnvConfig:
    """Tracking environment (``wbc.env.TrackingEnv``); see docs/wbc-env.md.

    Parameters
    ----------
    robot : str or None
        G1 MJCF path; None uses the cached mjlab G1 model.
    decimation : int, default 4
        Physics steps (200 Hz) per control step (50 Hz).
    episode_seconds : float, default 20.0
        Time-out (truncation); an episode also ends, truncated, at its clip's last frame.
    num_box_slots : int, default 8
        Smallest number of static box geoms per env; the pool grows to the dataset's largest
        primitive count (real stairs have 10-13 treads). A clip's primitives fill the first slots,
        the rest are parked.
    default_pose : {"knees_bent", "zero"}
        Default joint pose: action offset and reference of the joint-position observation.
    rewards : tuple of RewardTerm
        Reward table (function, weight, sigma, gated); defaults are the report's (``REWARDS``).
    terminations : tuple of TerminationTerm
        Failure terminations (function, threshold); ``TERMINATIONS`` by default.
    terminate_on_failure : bool, default True
        False: the failure rows are still evaluated (``info["terminations"]``, the gate) but do
        not end episodes (evaluation rollouts that go on after a fall).
    gate_height_width, gate_gravity_width : float, default 0.05, 0.1
        Widths of the recovery gate's logistic around the anchor-height and orientation
        termination thresholds.
    terrain_prob, sampler_alpha, sampler_uniform : float
        Adaptive sampler: terrain clip probability 0.2, failure EMA 0.001, 10% uniform.
    reset_pos_noise, reset_yaw_noise, reset_joint_noise : float
        Uniform reset noise: root x/y ±0.05 m, yaw ±0.2 rad, joints ±0.1 rad.
    fall_prob : float, default 0.1
        Fraction of flat-clip episodes that start from a fallen pose.
    fall_inclination_start, fall_inclination_max, fall_curriculum_step : float
        Trunk-inclination curriculum (rad): the sampled inclination's upper bound starts at
        ``start`` and grows by ``step`` (up to ``max`` = prone) whenever the recovery rate EMA of
        fallen starts exceeds ``fall_curriculum_success``.
    recovery_seconds : float, default 5.0
        A fallen start that has not recovered by then fails.
    recovered_gate : float, default 0.97
        A fallen start counts as recovered (failure terminations resume) once the recovery gate
        exceeds this (about: anchor height error < 0.07 m and gravity-z error < 0.45).
    randomize : bool, default True
        Domain randomization (startup, pushes, forces, mask, reference noise); off for evaluation.
    friction_static, friction_dynamic, restitution : (float, float)
    contact_min_damping_ratio : float, default 0.7
        Floor of the contact damping ratio that restitution maps to: MuJoCo has no bounce
        threshold, and a lower ratio makes resting foot contacts ring (ankle accelerations of
        hundreds of rad/s^2 while standing still).
    mass_scale : (float, float)
        Wrist/torso mass multiplier.
    torso_com_x, torso_com_yz : float
    joint_offset : float
    push_interval, push_lin_xy, push_lin_z, push_ang_rp, push_ang_yaw
    force_interval, force_max, torque_max
    mask_prob, mask_interval
        Root-translation mask: masked w.p. 2/3, resampled every 2-5 s.
    ref_noise : float
        Uniform noise on every reference-window value each step (not on ``ref_clean``).
    """

    robot: str | None = None
    decimation: int = 4
    episode_seconds: float = 20.0
    num_box_slots: int = 8
    default_pose: str = "knees_bent"
    rewards: tuple = REWARDS
    terminations: tuple = TERMINATIONS
    terminate_on_failure: bool = True
    gate_height_width: float = 0.05
    gate_gravity_width: float = 0.1
    soft_joint_limit_factor: float = 0.9
    terrain_prob: float = 0.2
    sampler_alpha: float = 0.001
    sampler_uniform: float = 0.1
    reset_pos_noise: float = 0.05
    reset_yaw_noise: float = 0.2
    reset_joint_noise: float = 0.1
    fall_prob: float = 0.1
    fall_inclination_start: float = 0.5
    fall_inclination_max: float = 1.5708
    fall_curriculum_step: float = 0.1
    fall_curriculum_success: float = 0.6
    recovery_seconds: float = 5.0
    recovered_gate: float = 0.97
    randomize: bool = True
    friction_static: tuple = (0.3, 1.6)
    friction_dynamic: tuple = (0.3, 1.2)
    restitution: tuple = (0.0, 0.5)
    contact_min_damping_ratio: float = 0.7
    mass_scale: tuple = (0.8, 2.5)
    torso_com_x: float = 0.025
    torso_com_yz: float = 0.05
    joint_offset: float = 0.01
    push_interval: tuple = (4.0, 6.0)
    push_lin_xy: float = 0.5
    push_lin_z: float = 0.2
    push_ang_rp: float = 0.52
    push_ang_yaw: float = 0.78
    force_interval: tuple = (2.0, 5.0)
    force_max: float = 5.0
    torque_max: float = 0.3
    mask_prob: float = 2.0 / 3.0
    mask_interval: tuple = (2.0, 5.0)
    ref_noise: float = 0.05

    def __post_init__(self):
        from wbc.rewards import REGISTRY
        from wbc.terminations import FAILURES
        for row in self.rewards:
            if not isinstance(row, RewardTerm) or row.func not in REGISTRY:
                raise ValueError(f"reward row {row!r}: expected a RewardTerm naming one of {sorted(REGISTRY)}")
        for row in self.terminations:
            if not isinstance(row, TerminationTerm) or row.func not in FAILURES:
                raise ValueError(f"termination row {row!r}: expected a TerminationTerm naming one of "
                                 f"{sorted(FAILURES)}")

    def threshold(self, func: str, default: float | None = None) -> float:
        """The threshold of termination row `func` (the recovery gate reads its own from here);
        `default` when the table has no such row (KeyError when no default is given)."""
        for row in self.terminations:
            if row.func == func:
                return float(row.threshold)
        if default is not None:
            return float(default)
        raise KeyError(f"no termination row {func!r} in {[r.func for r in self.terminations]}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "EnvConfig":
        known = {f.name for f in fields(cls)}
        out = {}
        for k, v in d.items():
            if k not in known:
                continue
            if k == "rewards":
                v = tuple(RewardTerm(**r) for r in v)
            elif k == "terminations":
                v = tuple(TerminationTerm(**r) for r in v)
            elif isinstance(v, list):
                v = tuple(v)
            out[k] = v
        return cls(**out)
