"""agents.vec.to_sb3: the native vector env as SB3's VecEnv, as DummyVecEnv of single envs is."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor, VecNormalize

import caster_env
from agents.residual import ResidualVectorWrapper, ResidualWrapper
from agents.vec import to_sb3

ENV_ID = caster_env.ENV_ID


def _both(k: int, max_steps: int, residual: float = 0.0):
    native = gym.make_vec(ENV_ID, num_envs=k, max_episode_steps=max_steps)
    if residual:
        native = ResidualVectorWrapper(native, residual)

    def single():
        env = gym.make(ENV_ID, max_episode_steps=max_steps)
        return ResidualWrapper(env, residual) if residual else env

    return to_sb3(native), DummyVecEnv([single for _ in range(k)])


@pytest.mark.parametrize("residual", [0.0, 0.25])
def test_steps_episode_ends_and_infos_are_dummy_vec_envs(residual):
    ours, theirs = _both(3, 7, residual)
    ours.seed(5)
    theirs.seed(5)
    np.testing.assert_array_equal(ours.reset(), theirs.reset())
    rng = np.random.default_rng(0)
    for step in range(16):
        actions = rng.uniform(-1, 1, (3, 8)).astype(np.float32)
        ours.step_async(actions)
        theirs.step_async(actions)
        got, want = ours.step_wait(), theirs.step_wait()
        np.testing.assert_array_equal(got[0], want[0])
        assert got[1].dtype == np.float32
        np.testing.assert_array_equal(got[1], want[1])
        np.testing.assert_array_equal(got[2], want[2])
        for mine, expected in zip(got[3], want[3], strict=True):
            assert mine["TimeLimit.truncated"] == expected["TimeLimit.truncated"]
            for key in ("pose", "estimated_positions", "time", "is_success"):
                np.testing.assert_array_equal(mine[key], expected[key])
            if "terminal_observation" in expected:
                np.testing.assert_array_equal(mine["terminal_observation"],
                                              expected["terminal_observation"])
            else:
                assert "terminal_observation" not in mine
        if got[2].any():  # the new episodes' reset infos
            assert step % 7 == 6
            for mine, expected in zip(ours.reset_infos, theirs.reset_infos, strict=True):
                np.testing.assert_array_equal(mine["pose"], expected["pose"])
                assert mine["time"] == expected["time"] == 0.0
    assert len({id(info) for info in got[3]}) == 3
    assert not np.shares_memory(got[3][0]["pose"], got[3][1]["pose"])


def test_ppo_trains_on_it_under_vec_normalize():
    venv = VecNormalize(VecMonitor(to_sb3(gym.make_vec(ENV_ID, num_envs=4))))
    model = PPO("MlpPolicy", venv, n_steps=32, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(256)
    assert model.num_timesteps == 256
    assert venv.obs_rms.count > 256  # the normaliser saw every step
    assert venv.get_attr("render_mode") == [None] * 4
    venv.close()


def test_only_same_step_autoreset_and_chosen_info_keys():
    sync = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="sync")  # NEXT_STEP
    with pytest.raises(ValueError, match="SAME_STEP"):
        to_sb3(sync)
    venv = to_sb3(gym.make_vec(ENV_ID, num_envs=2), info_keys=("is_success",))
    venv.reset()
    venv.step_async(np.zeros((2, 8)))
    infos = venv.step_wait()[3]
    assert set(infos[0]) == {"is_success", "TimeLimit.truncated"}
    with pytest.raises(ValueError, match="one set of options"):
        venv.set_options([{"goal": (1.0, 0.0, 0.0)}, {}])
        venv.reset()
