"""The Gymnasium environment bipedsym/Walk-v0 (`bipedsym.envs`, the gym extra)."""

from __future__ import annotations

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

import bipedsym.envs  # noqa: E402  (registers bipedsym/Walk-v0)
from bipedsym import Params, simulate  # noqa: E402
from bipedsym.control.walking import start_state  # noqa: E402
from bipedsym.pipeline import dataset  # noqa: E402


def test_env_passes_gymnasiums_checker():
    from gymnasium.utils.env_checker import check_env

    env = gym.make("bipedsym/Walk-v0", duration=1.0, render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)


def test_an_episode_is_simulate_with_the_same_moments_and_ends_at_a_fall():
    env = bipedsym.envs.WalkEnv(amplitude=0.02, duration=5.0)
    obs, info = env.reset(options={"terrain_seed": 7})
    actions = np.random.default_rng(0).normal(0.0, 20.0, size=(1000, 4))
    rows, rewards = [obs], []
    for a in actions:
        obs, reward, terminated, truncated, step_info = env.step(a)
        rows.append(obs)
        rewards.append(reward)
        if terminated or truncated:
            break
    assert terminated and not truncated and step_info["outcome"] == "fell"  # random moments: it falls
    p = Params()
    terrain = dataset.make_terrain(dataset.DatasetSettings(seed=7, amplitude=0.02, duration=5.0), 0.9)
    q0, qd0 = start_state(p, terrain)
    traj = simulate(p, terrain, lambda t, q, qd: actions[round(t / 0.005)], q0, qd0, 5.0)
    obs = np.array(rows)
    np.testing.assert_array_equal(obs[1:, :7], traj.q)
    np.testing.assert_array_equal(obs[1:, 7:14], traj.qd)
    np.testing.assert_array_equal(obs[1:, 14:16], traj.contact)
    # the reward: forward speed + alive bonus (not on the falling step) - the moments' cost
    speed = np.diff(obs[:, 0]) / 0.005
    alive = np.r_[np.ones(len(rewards) - 1), 0.0]
    np.testing.assert_allclose(rewards, speed + alive - 1e-4 * np.sum(actions[:len(rewards)] ** 2, axis=1),
                               rtol=1e-9, atol=1e-9)
    with pytest.raises(RuntimeError, match="episode ended"):
        env.step(np.zeros(4))


def test_the_seed_draws_the_terrain_and_truncation_comes_at_the_duration():
    env = bipedsym.envs.WalkEnv(duration=0.1, samples_per_step=5)
    _, a = env.reset(seed=3)
    _, b = env.reset(seed=3)
    _, c = env.reset(seed=4)
    assert a["terrain_seed"] == b["terrain_seed"] != c["terrain_seed"]
    steps = 0
    while True:
        _, _, terminated, truncated, info = env.step(np.zeros(4))
        steps += 1
        if terminated or truncated:
            break
    assert truncated and steps == 4 and info["t"] == pytest.approx(0.1)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"amplitude": -0.01}, "amplitude"),
    ({"samples_per_step": 0}, "samples_per_step == 0"),
    ({"max_moment": np.inf}, "max_moment"),
    ({"render_mode": "human"}, "render_mode == 'human'"),
])
def test_bad_settings_are_refused_by_name(kwargs, message):
    with pytest.raises(ValueError, match=message):
        bipedsym.envs.WalkEnv(**kwargs)


def test_bad_actions_and_order_are_refused():
    env = bipedsym.envs.WalkEnv()
    with pytest.raises(RuntimeError, match="before reset"):
        env.step(np.zeros(4))
    env.reset(seed=0)
    for bad in ([1.0, 2.0], [np.nan, 0, 0, 0]):
        with pytest.raises(ValueError, match="4 finite joint moments"):
            env.step(bad)
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"terrain": 1})


def test_the_vector_env_is_its_envs_side_by_side_with_next_step_autoreset():
    vec = gym.make_vec("bipedsym/Walk-v0", num_envs=3, vectorization_mode="vector_entry_point", duration=0.3)
    singles = [bipedsym.envs.WalkEnv(duration=0.3) for _ in range(3)]
    obs, infos = vec.reset(seed=10)
    for i, env in enumerate(singles):
        single_obs, info = env.reset(seed=10 + i)
        np.testing.assert_array_equal(obs[i], single_obs)
        assert infos["terrain_seed"][i] == info["terrain_seed"]
    actions = np.random.default_rng(2).normal(0.0, 40.0, size=(150, 3, 4))
    ended = [False] * 3
    resets = [0, 0, 0]
    for k in range(150):
        obs, rewards, terminated, truncated, _ = vec.step(actions[k])
        for i, env in enumerate(singles):
            if ended[i]:
                expected = (env.reset()[0], 0.0, False, False)
                resets[i] += 1
            else:
                expected = env.step(actions[k, i])[:4]
            np.testing.assert_array_equal(obs[i], expected[0])
            assert (rewards[i], terminated[i], truncated[i]) == tuple(expected[1:])
            ended[i] = bool(terminated[i] or truncated[i])
    assert min(resets) >= 1  # every environment ended (a fall or the 0.3 s) and was reset at least once
    with pytest.raises(ValueError, match=r"actions must have shape \(3, 4\)"):
        vec.step(np.zeros((2, 4)))
    # a bad action anywhere changes nothing: no environment is reset or stepped
    before = [(env.sim.t, env.sim.q.copy()) for env in vec.unwrapped.envs]
    bad = np.zeros((3, 4))
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match="4 finite joint moments"):
        vec.step(bad)
    envs = vec.unwrapped.envs
    assert all(env.sim.t == t and np.array_equal(env.sim.q, q) for env, (t, q) in zip(envs, before, strict=True))


def test_actions_beyond_the_limit_are_clipped_and_the_reward_spans_the_step():
    a, b = bipedsym.envs.WalkEnv(samples_per_step=4), bipedsym.envs.WalkEnv(samples_per_step=4)
    start, _ = a.reset(seed=1)
    b.reset(seed=1)
    obs_a, reward_a, terminated, *_ = a.step([1e4, -1e4, 0.0, 0.0])
    obs_b, reward_b, *_ = b.step([150.0, -150.0, 0.0, 0.0])  # the limit, max_moment
    np.testing.assert_array_equal(obs_a, obs_b)
    assert not terminated and reward_a == reward_b and b.sim.t == pytest.approx(0.02)
    expected = (obs_b[0] - start[0]) / 0.02 + 1.0 - 1e-4 * 2 * 150.0**2  # speed over the 4 samples + alive - cost
    assert reward_b == pytest.approx(expected, rel=1e-12)

