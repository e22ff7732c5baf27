"""Configuration dataclasses for wbc.

Each part of the system owns one frozen dataclass of named parameters with documented defaults
(scikit-learn style): change one by passing it by name, e.g. ``PPOConfig(num_epochs=3)``.

The trainer's part (``ModelConfig``, ``PPOConfig``, ``TrainConfig`` and ``PRESETS``) lives in the
first section; the environment's part (``EnvConfig``) lives in its own section below.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace

# ---------------------------------------------------------------------------------------------
# Trainer part: model, PPO, training loop, presets
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ModelConfig:
    """Behaviour world model (policy) and critic sizes.

    Parameters
    ----------
    prop_dim, action_dim, ref_dim, critic_dim : int
        Interface sizes (67, 29, 440, 1756): proprioception, action, reference window, privileged
        critic observation.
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
    init_noise_std : float, default 1.0
        Initial action standard deviation (learned, state independent).
    normalize_observations : bool, default True
        Running mean/std normalization of every observation input (rsl_rl's empirical
        normalization); statistics are updated during collection and saved with the model.
    """

    prop_dim: int = 67
    action_dim: int = 29
    ref_dim: int = 440
    critic_dim: int = 1756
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
    desired_kl : float, default 0.01
        Adaptive schedule: LR /= ``lr_factor`` when KL > 2 * desired, *= when KL < desired / 2.
    lr_factor : float, default 1.5
    lr_min, lr_max : float, default 1e-5, 1e-2
    max_grad_norm : float, default 1.0
    normalize_advantages : bool, default True
    recon_coef, cycle_coef, state_coef, behavior_coef : float
        Auxiliary loss weights from the report: 0.01, 1.0, 0.02, 0.01.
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
    lr_factor: float = 1.5
    lr_min: float = 1e-5
    lr_max: float = 1e-2
    max_grad_norm: float = 1.0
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
    model, ppo : ModelConfig, PPOConfig
    """

    num_envs: int = 64
    iterations: int = 1000
    seed: int = 0
    num_threads: int = 2
    save_every: int = 50
    model: ModelConfig = field(default_factory=ModelConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        d = dict(d)
        model = ModelConfig(**_tuples(ModelConfig, d.pop("model", {})))
        ppo = PPOConfig(**_tuples(PPOConfig, d.pop("ppo", {})))
        known = {f.name for f in fields(cls)}
        return cls(model=model, ppo=ppo, **{k: v for k, v in d.items() if k in known})


def _tuples(cls, d: dict) -> dict:
    """Lists read back from a checkpoint become tuples again; unknown keys are dropped."""
    known = {f.name for f in fields(cls)}
    return {k: tuple(v) if isinstance(v, list) else v for k, v in d.items() if k in known}


#: Model presets. ``paper`` is the report's size (~4.9M policy parameters); ``tiny`` is for CPU tests.
PRESETS: dict[str, ModelConfig] = {
    "paper": ModelConfig(),
    "small": ModelConfig(width=128, num_layers=4, num_heads=4, encoder_hidden=(256, 128),
                         decoder_hidden=(128, 256), critic_hidden=(256, 128)),
    "tiny": ModelConfig(width=64, num_layers=2, num_heads=2, window=8, ffn_ratio=2,
                        encoder_hidden=(64,), decoder_hidden=(64,), critic_hidden=(64, 64)),
}


def preset(name: str, **train_overrides) -> TrainConfig:
    """A `TrainConfig` with the named model preset; keyword arguments override TrainConfig fields."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    return replace(TrainConfig(model=PRESETS[name]), **train_overrides)


# ---------------------------------------------------------------------------------------------
# Environment part (EnvConfig) goes below this line; owned by the environment.
# ---------------------------------------------------------------------------------------------
