"""Training loop: collection, PPO updates, logging (rich, CSV, TensorBoard), checkpoints, resume.

    from wbc.train import train, load_policy
    train("data.parquet", "runs/g1", preset_name="tiny", iterations=2)
    policy = load_policy("runs/g1/checkpoint.pt")       # TrackingPolicy: reset() / act()

Layout of a run directory::

    runs/g1/checkpoint.pt              latest checkpoint (what --resume continues from)
    runs/g1/checkpoints/iter_000050.pt every --save-every iterations
    runs/g1/log.csv                    one row per iteration
    runs/g1/tb/                        TensorBoard events (when tensorboard is installed)
    runs/g1/config.json                the run's TrainConfig (model, PPO and env: reward table too)
"""

from __future__ import annotations

import csv
import json
import time
from collections import deque
from dataclasses import replace
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from wbc.config import TrainConfig, preset
from wbc.mlp_policy import MLPPolicy, build_model, cache_config
from wbc.model import Critic, KVCache, TrackingPolicy
from wbc.ppo import PPO

CHECKPOINT = "checkpoint.pt"
CHECKPOINT_VERSION = 1


class TrainError(RuntimeError):
    """A problem the user can fix (missing dataset, wrong schema, bad resume); no traceback."""


class Trainer:
    """Owns the env, the model, the critic and the PPO learner of one run."""

    def __init__(self, env, cfg: TrainConfig, out_dir: str | Path | None = None,
                 quiet: bool = False, log: Callable[[str], None] = print):
        self.env, self.cfg = env, cfg
        self.out = Path(out_dir) if out_dir is not None else None
        self.quiet, self.log = quiet, log
        torch.manual_seed(cfg.seed)
        np.random.seed(cfg.seed)
        self.model = build_model(cfg.model_type, cfg.model)
        self.critic = Critic(cfg.model)
        self.device = resolve_device(getattr(cfg, "device", "cpu"), log)
        self.ppo = PPO(self.model, self.critic, env.num_envs, cfg.ppo,
                       torch.Generator().manual_seed(cfg.seed), device=self.device)
        self.iteration = 0
        self.total_steps = 0
        # the last 100 episodes; "length_reference_start": those started in the reference pose
        # (a fallen start that never rises lasts its whole recovery time, whatever the tracking)
        self.episodes: dict[str, deque] = {k: deque(maxlen=100) for k in ("return", "length", "length_reference_start")}
        self.obs = None
        self._tb = None
        self._tb_checked = False

    # -- one iteration ---------------------------------------------------------------------
    def collect(self) -> dict:
        """One rollout of `num_steps` steps per env; returns collection statistics."""
        if self.obs is None:
            self.obs = self.env.reset()
        ppo, env = self.ppo, self.env
        n, steps_per_env = env.num_envs, self.cfg.ppo.num_steps
        groups = self._groups()
        torch_threads = torch.get_num_threads()
        torch.set_num_threads(max(1, int(getattr(self.cfg, "collect_torch_threads", torch_threads))))
        t0 = time.perf_counter()
        reward_sum, terms = 0.0, {}
        causes = dict.fromkeys(getattr(env, "end_causes", ()), 0)

        def absorb(result):
            nonlocal reward_sum
            reward_sum += float(np.sum(result.reward))
            for name, value in (result.info.get("reward_terms") or {}).items():
                terms[name] = terms.get(name, 0.0) + float(np.sum(value))
            episode = result.info.get("episode") or {}
            self.episodes["return"].extend(np.asarray(episode.get("return", []), float).tolist())
            lengths = np.asarray(episode.get("length", []), float)
            self.episodes["length"].extend(lengths.tolist())
            fallen = np.asarray(episode.get("fallen_start", np.zeros(len(lengths), bool)), bool)
            self.episodes["length_reference_start"].extend(lengths[~fallen].tolist())
            for cause in episode.get("cause", ()):
                causes[cause] = causes.get(cause, 0) + 1

        try:
            self._rollout(groups, absorb)
        finally:
            torch.set_num_threads(torch_threads)
        ppo.finish_rollout(self.obs)
        seconds = time.perf_counter() - t0
        steps = steps_per_env * n
        self.total_steps += steps
        stats = {"collect/seconds": seconds, "collect/steps_per_s": steps / seconds,
                 "reward/mean_step": reward_sum / steps}
        stats.update({f"reward_terms/{k}": v / steps for k, v in terms.items()})
        # which termination ended the episodes of this iteration (counts per cause)
        stats.update({f"episode_end/{k}": float(v) for k, v in causes.items()})
        return stats

    def _rollout(self, groups, absorb) -> None:
        ppo, env, steps_per_env = self.ppo, self.env, self.cfg.ppo.num_steps
        if groups is None:
            ppo.start_rollout()
            for _ in range(steps_per_env):
                result = env.step(ppo.act(self.obs))
                ppo.process_step(result)
                absorb(result)
                self.obs = result.obs
            return
        # split-batch pipelining: the physics of group k runs in the env's worker threads while
        # the main thread computes the actions of group k + 1; then one vectorized pass finishes
        # the step of all envs. The schedule is fixed, so the env's random stream is deterministic.
        ppo.start_rollout(groups)
        obs, n = self.obs, env.num_envs
        try:
            for _ in range(steps_per_env):
                for k, g in enumerate(groups):
                    env.step_begin(ppo.act(obs[g], k), g.start, g.stop)
                result = env.step_end(0, n)
                for k, g in enumerate(groups):
                    ppo.process_step(_group_result(result, g), k)
                absorb(result)
                obs = result.obs
        except BaseException:
            env.drain()                         # never leave physics running on an error
            raise
        self.obs = obs

    def _groups(self) -> list[slice] | None:
        """Contiguous env groups for split-batch collection, or None (whole-batch steps)."""
        k, n = int(getattr(self.cfg, "env_groups", 1)), self.env.num_envs
        if k < 2 or n < k or not hasattr(self.env, "step_begin"):
            return None
        bounds = np.linspace(0, n, k + 1).round().astype(int)
        return [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]

    def iterate(self) -> dict:
        t0 = time.perf_counter()
        stats = self.collect()
        t1 = time.perf_counter()
        threads = torch.get_num_threads()
        torch.set_num_threads(max(1, int(getattr(self.cfg, "update_torch_threads", 0)) or threads))
        try:
            stats.update(self.ppo.update())
        finally:
            torch.set_num_threads(threads)
        t2 = time.perf_counter()
        self.iteration += 1
        steps = self.cfg.ppo.num_steps * self.env.num_envs
        stats.update({"iteration": self.iteration, "total_steps": self.total_steps,
                      "update/seconds": t2 - t1, "perf/samples_per_s": steps / (t2 - t0),
                      "episode/mean_return": _mean(self.episodes["return"]),
                      "episode/mean_length": _mean(self.episodes["length"]),
                      "episode/mean_length_reference_start": _mean(self.episodes["length_reference_start"])})
        return stats

    def run(self, iterations: int) -> list[dict]:
        """Run until `iterations` in total (counting those before a resume)."""
        history = []
        save_every = max(1, self.cfg.save_every)
        with _progress(self.quiet, iterations, self.iteration) as bar:
            while self.iteration < iterations:
                stats = self.iterate()
                history.append(stats)
                self._log(stats)
                bar(stats)
                if self.out is not None and self.iteration % save_every == 0:
                    self.save(self.out / "checkpoints" / f"iter_{self.iteration:06d}.pt")
        if self.out is not None:
            self.save(self.out / CHECKPOINT)
        if self._tb is not None:
            self._tb.flush()
        return history

    # -- logging ---------------------------------------------------------------------------
    def _log(self, stats: dict) -> None:
        if self.out is None:
            return
        self.out.mkdir(parents=True, exist_ok=True)
        path = self.out / "log.csv"
        row = {k: v for k, v in stats.items() if isinstance(v, (int, float))}
        new = not path.exists()
        with path.open("a", newline="") as f:
            fieldnames = list(row) if new else next(csv.reader(open(path)))
            writer = csv.DictWriter(f, fieldnames=fieldnames, extrasaction="ignore")
            if new:
                writer.writeheader()
            writer.writerow(row)
        tb = self._tensorboard()
        if tb is not None:
            for k, v in row.items():
                if k != "iteration":
                    tb.add_scalar(k, v, self.iteration)

    def _tensorboard(self):
        if not self._tb_checked:
            self._tb_checked = True
            try:
                from torch.utils.tensorboard import SummaryWriter
                self._tb = SummaryWriter(str(self.out / "tb"), purge_step=self.iteration + 1)
            except Exception as error:          # tensorboard not installed: CSV only
                self.log(f"note: TensorBoard logging off ({error.__class__.__name__}: {error}); "
                         f"install `tensorboard` to enable it. CSV log: {self.out / 'log.csv'}")
        return self._tb

    # -- checkpoints -----------------------------------------------------------------------
    def state_dict(self) -> dict:
        obs = self.obs
        return {
            "version": CHECKPOINT_VERSION,
            "config": self.cfg.to_dict(),
            "iteration": self.iteration,
            "total_steps": self.total_steps,
            "model": self.model.state_dict(),
            "critic": self.critic.state_dict(),
            "ppo": self.ppo.state_dict(),
            "rng": {"torch": torch.get_rng_state(), "numpy": np.random.get_state()},
            "env": self.env.state_dict(),
            "obs": None if obs is None else {k: np.array(getattr(obs, k)) for k in
                                             ("prop", "prev_action", "ref", "ref_clean", "critic")},
            "episodes": {k: list(v) for k, v in self.episodes.items()},
        }

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        torch.save(self.state_dict(), tmp)
        tmp.replace(path)                         # never leave a half-written checkpoint
        return path

    def load_state_dict(self, d: dict) -> None:
        self.model.load_state_dict(d["model"])
        self.critic.load_state_dict(d["critic"])
        self.ppo.load_state_dict(d["ppo"])
        self.iteration, self.total_steps = int(d["iteration"]), int(d["total_steps"])
        torch.set_rng_state(d["rng"]["torch"])
        np.random.set_state(d["rng"]["numpy"])
        for k, v in d.get("episodes", {}).items():
            self.episodes[k].extend(v)
        fresh = self.env.reset()
        self.env.load_state_dict(d["env"])
        if getattr(self.env, "resumes_episodes", False) and d.get("obs") is not None:
            # the env restored its episodes exactly: continue from the saved observation and cache
            self.obs = type(fresh)(**d["obs"])
        else:
            # the env restarts its episodes (its state_dict holds sampler and RNG, not physics)
            self.obs = fresh
            self.ppo.cache = KVCache.empty(cache_config(self.model), self.env.num_envs)
            self.ppo.episode_start[:] = False


def _group_result(result, g: slice):
    """The rewards and done flags of envs `g` of a step result (what `PPO.process_step` reads)."""
    return type(result)(obs=None, reward=result.reward[g], terminated=result.terminated[g],
                        truncated=result.truncated[g])


def _mean(values) -> float:
    return float(np.mean(values)) if len(values) else float("nan")


class _progress:
    """A rich progress bar with iteration, samples/s, mean reward and episode length."""

    def __init__(self, quiet: bool, total: int, done: int):
        self.quiet, self.total, self.done = quiet, total, done

    def __enter__(self):
        if self.quiet:
            return lambda stats: None
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
        self.progress = Progress(TextColumn("[bold]train"), BarColumn(), MofNCompleteColumn(),
                                 TextColumn("{task.fields[info]}"), TimeRemainingColumn())
        self.progress.__enter__()
        task = self.progress.add_task("train", total=self.total, completed=self.done, info="")

        def update(stats: dict) -> None:
            info = (f"{stats['perf/samples_per_s']:7.0f} samples/s  reward {stats['reward/mean_step']:+.4f}"
                    f"  ep.len {stats['episode/mean_length']:6.1f}  ep.ret {stats['episode/mean_return']:+.3f}")
            self.progress.update(task, completed=stats["iteration"], info=info)
        return update

    def __exit__(self, *exc):
        if not self.quiet:
            self.progress.__exit__(*exc)


# ------------------------------------------------------------------------------ entry points --

def resolve_device(device: str, log: Callable[[str], None] = print) -> str:
    """The torch device of the model update: "cpu", or "cuda" where a CUDA GPU is present (with a
    one-line note and "cpu" where none is)."""
    device = str(device or "cpu")
    if device.startswith("cuda"):
        if torch.cuda.is_available():
            return device
        log(f"note: --device {device}: no CUDA GPU available to torch {torch.__version__}; "
            f"training on the CPU")
        return "cpu"
    if device != "cpu":
        raise TrainError(f"--device must be cpu or cuda, not {device!r}")
    return device


def make_env(data: str | Path, num_envs: int, seed: int, num_threads: int, env_cfg=None,
             holdout: bool = False, no_terrain: bool = False):
    """The real TrackingEnv over a Parquet dataset, with user-readable errors; `holdout` leaves
    out the clips `wbc eval` holds out (`wbc.splits`, default fraction and seed); `no_terrain`
    keeps only the clips without primitives."""
    path = Path(data)
    if not path.exists():
        raise TrainError(f"dataset not found: {path} (expected a .parquet file or a folder of part files "
                         f"written by `terrainforge annotate`)")
    from wbc.data import MotionLibrary
    from wbc.env import TrackingEnv
    try:
        if holdout or no_terrain:
            from wbc.splits import read_records, split_records
            records = read_records(path)
            records = split_records(records)[0] if holdout else records
            if no_terrain:
                records = [r for r in records if not r.primitives]
                if not records:
                    raise TrainError(f"{path}: --no-terrain: the dataset holds no clips without primitives")
            library = MotionLibrary(records, source=str(path))
        else:
            library = MotionLibrary.from_dataset(path)
    except ValueError as error:               # DatasetError, MotionLibraryError: wrong schema etc.
        raise TrainError(str(error)) from error
    if library.num_clips == 0:
        raise TrainError(f"{path}: the dataset holds no clips")
    return TrackingEnv(library, num_envs, cfg=env_cfg, seed=seed, num_threads=num_threads)


def train(data: str | Path | None, out: str | Path, preset_name: str = "paper",
          num_envs: int | None = None, iterations: int = 1000, resume: bool = False,
          seed: int | None = None, num_threads: int = 2, save_every: int = 50, quiet: bool = False,
          env_factory: Callable | None = None, log: Callable[[str], None] = print,
          model_overrides: dict | None = None, ppo_overrides: dict | None = None,
          env_groups: int | None = None, env_overrides: dict | None = None,
          device: str | None = None, holdout: bool = False, model_type: str = "bwm",
          no_terrain: bool = False) -> Trainer:
    """Train (or with `resume`, continue) a run in `out` up to `iterations` iterations in total.

    `model_overrides` / `ppo_overrides` / `env_overrides` replace fields of the preset's
    ModelConfig / PPOConfig / EnvConfig (new runs only; a resumed run keeps its own configuration);
    `env_groups` likewise sets `TrainConfig.env_groups` (split-batch collection); `holdout` trains
    without the clips `wbc eval` holds out (`wbc.splits`). `model_type` ("bwm" or "mlp", the
    "w/o BWM" ablation) and `no_terrain` (train only on clips without primitives) are recorded
    in the TrainConfig (new runs only; a resumed run keeps its own). `device`
    ("cpu" or "cuda") is where the model update runs (collection stays on the CPU); a resumed run
    may change it.
    `env_factory(num_envs, seed, num_threads)` replaces the real env (tests use a fake one).
    Returns the `Trainer` after the run.
    """
    out = Path(out)
    torch.set_num_threads(max(1, num_threads))
    checkpoint = None
    if resume:
        path = out / CHECKPOINT
        if not path.exists():
            raise TrainError(f"--resume: no checkpoint at {path}")
        checkpoint = _load(path)
        cfg = TrainConfig.from_dict(checkpoint["config"])
        if num_envs is not None and num_envs != cfg.num_envs:
            raise TrainError(f"--resume: the run has {cfg.num_envs} envs, not {num_envs}")
        if seed is not None and seed != cfg.seed:
            raise TrainError(f"--resume: the run was seeded with {cfg.seed}, not {seed}")
        cfg = replace(cfg, iterations=iterations, num_threads=num_threads, save_every=save_every,
                      device=device or cfg.device)
    else:
        try:
            cfg = preset(preset_name, num_envs=num_envs or TrainConfig.num_envs, iterations=iterations,
                         seed=seed or 0, num_threads=num_threads, save_every=save_every)
        except ValueError as error:
            raise TrainError(str(error)) from error
        std = (model_overrides or {}).get("init_noise_std", 1.0)
        if not (std > 0 and np.isfinite(std)):
            raise TrainError(f"--init-std must be a positive number, not {std}")
        try:
            cfg = replace(cfg, model=replace(cfg.model, **(model_overrides or {})),
                          ppo=replace(cfg.ppo, **(ppo_overrides or {})),
                          env=replace(cfg.env, **(env_overrides or {})), device=device or "cpu",
                          model_type=model_type, no_terrain=bool(no_terrain))
            build_model(cfg.model_type, cfg.model)      # an unknown model type fails here
        except (TypeError, ValueError) as error:
            raise TrainError(f"bad configuration override: {error}") from error
        if env_groups is not None:
            cfg = replace(cfg, env_groups=int(env_groups))
        if (out / CHECKPOINT).exists():
            raise TrainError(f"{out} already holds a run; pass --resume to continue it or choose "
                             f"another --out")
    if env_factory is None:
        env = make_env(data, cfg.num_envs, cfg.seed, num_threads, cfg.env, holdout=holdout,
                       no_terrain=cfg.no_terrain)
    else:
        env = env_factory(cfg.num_envs, cfg.seed, num_threads)
    trainer = Trainer(env, cfg, out, quiet=quiet, log=log)
    if checkpoint is not None:
        trainer.load_state_dict(checkpoint)
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2))
    if not quiet:
        shape = (f"MLP {'x'.join(map(str, cfg.model.mlp_hidden))}" if cfg.model_type == "mlp"
                 else f"{cfg.model.width}x{cfg.model.num_layers}")
        log(f"wbc train: {cfg.num_envs} envs, preset model {shape} "
            f"({trainer.model.policy_parameters() / 1e6:.2f}M policy parameters), "
            f"iterations {trainer.iteration} -> {cfg.iterations}, out {out}")
    trainer.run(cfg.iterations)
    if hasattr(env, "close"):
        env.close()
    return trainer


def _load(path: str | Path) -> dict:
    try:
        # Our own checkpoints hold numpy RNG states and env state: load only files you trust.
        return torch.load(path, map_location="cpu", weights_only=False)
    except Exception as error:
        raise TrainError(f"{path}: not a readable checkpoint ({error})") from error


def load_model(checkpoint: str | Path):
    """The policy network of a checkpoint file or run directory (`BehaviorWorldModel` or
    `MLPPolicy`, as its TrainConfig's `model_type` says), in eval mode."""
    path = Path(checkpoint)
    if path.is_dir():
        path = path / CHECKPOINT
    if not path.exists():
        raise TrainError(f"checkpoint not found: {path}")
    d = _load(path)
    cfg = TrainConfig.from_dict(d["config"])
    try:
        model = build_model(cfg.model_type, cfg.model)
    except ValueError as error:
        raise TrainError(f"{path}: {error}") from error
    model.load_state_dict(d["model"])
    return model.eval()


def load_policy(checkpoint: str | Path, filter_commands: bool = True, radius: float = 3.0,
                deterministic: bool = True) -> TrackingPolicy:
    """A `TrackingPolicy` (model in eval mode, KV cache, command filter) from a behaviour world
    model checkpoint file or run directory."""
    model = load_model(checkpoint)
    if isinstance(model, MLPPolicy):
        raise TrainError(f"{checkpoint}: an MLP run (--model mlp) has no KV cache or command filter; "
                         f"use wbc.train.load_model and wbc.deploy.DeployedPolicy.from_model")
    return TrackingPolicy(model, filter_commands=filter_commands, radius=radius,
                          deterministic=deterministic)
