"""PPO: GAE, timeout bootstrap, rollout/update log-prob parity, env-split minibatches, learning."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from wbc.config import PRESETS, PPOConfig  # noqa: E402
from wbc.model import BehaviorWorldModel, Critic  # noqa: E402
from wbc.ppo import PPO  # noqa: E402
from wbc.storage import gae  # noqa: E402

from fake_env import FakeTrackingEnv, StepResult  # noqa: E402

TINY = PRESETS["tiny"]


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _learner(num_envs, seed=0, **ppo):
    torch.manual_seed(seed)
    model, critic = BehaviorWorldModel(TINY), Critic(TINY)
    return PPO(model, critic, num_envs, PPOConfig(**ppo), torch.Generator().manual_seed(seed))


def _rollout(ppo, env, obs):
    ppo.start_rollout()
    rewards = []
    for _ in range(ppo.cfg.num_steps):
        result = env.step(ppo.act(obs))
        ppo.process_step(result)
        rewards.append(result.reward.mean())
        obs = result.obs
    ppo.finish_rollout(obs)
    return obs, float(np.mean(rewards))


def test_gae_hand_computed_with_timeout():
    gamma, lam = 0.9, 0.8
    values = torch.tensor([[0.5, 1.0, 1.5]])
    # step 1 times out: its reward carries the bootstrap gamma * V(s_1) (added by process_step)
    rewards = torch.tensor([[1.0, 2.0 + gamma * 1.0, 3.0]])
    dones = torch.tensor([[False, True, False]])
    adv, ret = gae(rewards, values, dones, torch.tensor([2.0]), gamma, lam)
    # t=2: 3 + .9*2 - 1.5 = 3.3; t=1 (done): 2.9 - 1 = 1.9; t=0: 1 + .9*1 - .5 + .72*1.9 = 2.768
    torch.testing.assert_close(adv, torch.tensor([[2.768, 1.9, 3.3]]))
    torch.testing.assert_close(ret, torch.tensor([[3.268, 2.9, 4.8]]))


def test_timeout_bootstrap_and_cache_reset_in_process_step():
    env = FakeTrackingEnv(num_envs=3, seed=0)
    ppo = _learner(3, num_steps=4)
    obs = env.reset()
    ppo.start_rollout()
    ppo.act(obs)
    values = ppo.storage.values[:, 0].clone()
    result = StepResult(obs, np.array([1.0, 1.0, 1.0], np.float32), np.array([False, True, False]),
                        np.array([True, False, False]))
    ppo.process_step(result)
    expected = torch.tensor([1.0, 1.0, 1.0]) + torch.tensor([0.99, 0, 0]) * values
    torch.testing.assert_close(ppo.storage.rewards[:, 0], expected)
    assert ppo.cache.pos.tolist() == [0, 0, 1]
    assert ppo.cache.valid.sum(1).tolist() == [0, 0, 1]
    assert ppo.episode_start.tolist() == [True, True, False]


def test_update_recompute_with_saved_prefix_reproduces_rollout_log_probs():
    cfg = TINY
    env = FakeTrackingEnv(num_envs=6, seed=1, episode_length=13, terminate_prob=0.05)
    ppo = _learner(6, num_steps=2 * cfg.window + 3)
    obs = env.reset()
    obs, _ = _rollout(ppo, env, obs)
    ppo.update()                                  # parameters change between the rollouts
    obs, _ = _rollout(ppo, env, obs)              # this rollout starts from a non-empty prefix
    s = ppo.storage
    assert s.prefix.valid.any() and s.dones.any() and s.episode_start.any()
    recomputed = ppo.recompute_log_probs()
    torch.testing.assert_close(recomputed, s.log_probs, atol=1e-5, rtol=1e-5)
    # without the prefix the first frames would differ: the prefix matters
    empty = s.minibatch(torch.arange(6))
    empty["prefix"].valid[:] = False
    differs = (ppo.evaluate(empty)["log_prob"] - s.log_probs).abs()[:, 0]
    assert differs[s.prefix.valid.any(1)].max() > 1e-4


def test_minibatches_split_by_env_not_time():
    ppo = _learner(8, num_steps=5)
    ppo.start_rollout()
    batches = list(ppo.storage.minibatches(4, torch.Generator().manual_seed(0)))
    assert len(batches) == 4
    assert all(b["actions"].shape[:2] == (2, 5) for b in batches)
    assert all(b["prefix"].k.shape[1] == 2 for b in batches)


def test_ppo_improves_trivial_task():
    """reward = -mean((a - target)^2): the action mean moves to the target, the std shrinks."""
    env = FakeTrackingEnv(num_envs=16, seed=0, episode_length=48)
    ppo = _learner(16, num_steps=16, gamma=0.5, lam=0.9)
    target = torch.tensor(env.target)
    obs = env.reset()
    history, errors = [], []
    for _ in range(20):
        obs, mean_reward = _rollout(ppo, env, obs)
        errors.append(((ppo.storage.action_mean - target) ** 2).mean().item())
        ppo.update()
        history.append(mean_reward)
    first, last = np.mean(history[:3]), np.mean(history[-3:])
    assert last > first + 0.05, (first, last)
    assert errors[-1] < 0.5 * errors[0], errors
    assert torch.exp(ppo.model.log_std).mean() < 1.0


def test_learning_rate_is_adapted_once_per_update_on_the_update_kl():
    """The rate is constant within an update (no saw-tooth down to lr_min: per-minibatch
    adaptation on the KL to the rollout policy, which only grows within an update, ended every
    update at the floor) and moves by lr_factor on the update's KL afterwards."""
    env = FakeTrackingEnv(num_envs=8, seed=0, episode_length=48)
    ppo = _learner(8, num_steps=8, learning_rate=1e-3)
    obs = env.reset()
    rates = [ppo.learning_rate]
    for _ in range(4):
        obs, _ = _rollout(ppo, env, obs)
        before = ppo.learning_rate
        stats = ppo.update()
        assert stats["policy/mean_learning_rate"] == pytest.approx(before, rel=1e-6)   # constant inside
        kl, cfg = stats["policy/update_kl"], ppo.cfg
        expect = before / cfg.lr_factor if kl > 2 * cfg.desired_kl else (
            before * cfg.lr_factor if kl < cfg.desired_kl / 2 else before)
        assert ppo.learning_rate == pytest.approx(min(max(expect, cfg.lr_min), cfg.lr_max))
        rates.append(ppo.learning_rate)
    assert min(rates) > 10 * ppo.cfg.lr_min, rates


def test_state_loss_is_the_squared_norm_over_dimensions():
    """The report's lambda_state ||s_hat_{t+1} - s_{t+1}||^2: a sum over the 67 dimensions (a mean
    made it 67x weaker), averaged over the steps whose episode goes on."""
    env = FakeTrackingEnv(num_envs=4, seed=1, episode_length=5)
    ppo = _learner(4, num_steps=6)
    _rollout(ppo, env, env.reset())
    b = ppo.storage.minibatch(torch.arange(4))
    with torch.no_grad():
        e = ppo.evaluate(b)
        m = ppo.model
        z = m.encode(b["ref"])[:, :6]
        out = m.core_sequence(b["prop"][:, :6], b["prev_action"], z, b["prefix"], b["episode_start"],
                              b["positions"])
    sq = ((out.next_prop - b["prop"][:, 1:]) ** 2).sum(-1)
    alive = ~b["dones"]
    assert b["dones"].any()
    torch.testing.assert_close(e["state"], sq[alive].mean())
