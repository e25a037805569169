"""agents.training on tiny budgets: same seed -> same run, the run folder is whole and loads, a
resume continues where the last checkpoint left off, and a failed start leaves no folder."""

import csv
import pickle
import shutil
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3.common.save_util import load_from_zip_file

import caster_env
from agents.evaluation import episode_seeds, run_episode
from agents.registry import load_policy
from agents.run_folder import CHECKPOINTS, EVAL_COLUMNS, RunConfig, latest_checkpoint
from agents.training import segment_seeds, train
from caster_env.config import EnvConfig

# SB3's evaluation sums an episode's rewards in float32 (VecMonitor): each of at most
# MAX_EPISODE_STEPS additions rounds by 2**-24 of the running sum
FLOAT32_SUM = caster_env.MAX_EPISODE_STEPS * 2.0**-24


def quiet(_: str) -> None:
    pass


@pytest.fixture(scope="session")
def run_tiny(tiny_hyperparameters):
    """``run(folder, out, ...)``: train a tiny PPO run into ``folder / out``."""

    def run(folder: Path, out: str, *, seed: int = 0, n_envs: int = 1, timesteps: int = 512,
            episodes: int = 1, **options) -> Path:
        train(algo="ppo", timesteps=timesteps,
              hyperparameters=tiny_hyperparameters(folder, episodes), n_envs=n_envs, seed=seed,
              out=folder / out, log=quiet, **options)
        return folder / out

    return run


def policy_parameters(path: Path) -> dict[str, torch.Tensor]:
    return load_from_zip_file(path, device="cpu")[1]["policy"]


def eval_rows(folder: Path) -> list[dict[str, str]]:
    with (folder / "eval.csv").open(newline="") as file:
        return list(csv.DictReader(file))


@pytest.fixture(scope="module")
def twist_run(tmp_path_factory: pytest.TempPathFactory, run_tiny) -> Path:
    """A finished 512-timestep PPO run in twist mode, evaluated on 2 held-out episodes."""
    folder = tmp_path_factory.mktemp("twist")
    return run_tiny(folder, "run", episodes=2, env_config={"action_mode": "twist"})


@pytest.mark.parametrize("n_envs", [1, 2])
def test_the_same_seed_gives_the_same_run(tmp_path: Path, n_envs: int, run_tiny) -> None:
    first = run_tiny(tmp_path, "a", n_envs=n_envs, timesteps=256)
    second = run_tiny(tmp_path, "b", n_envs=n_envs, timesteps=256)
    # every column but the wall time ("seconds") is the same to the last digit
    timeless = [[{k: v for k, v in row.items() if k != "seconds"} for row in eval_rows(run)]
                for run in (first, second)]
    assert timeless[0] == timeless[1]
    a, b = policy_parameters(first / "model.zip"), policy_parameters(second / "model.zip")
    assert all(torch.equal(a[key], b[key]) for key in a)
    stats = [pickle.loads((run / "vecnormalize.pkl").read_bytes()) for run in (first, second)]
    np.testing.assert_array_equal(stats[0].obs_rms.mean, stats[1].obs_rms.mean)
    if n_envs == 1:  # and the seed matters
        other = run_tiny(tmp_path, "c", seed=1, timesteps=256)
        c = policy_parameters(other / "model.zip")
        assert not all(torch.equal(a[key], c[key]) for key in a)


def test_training_and_evaluation_seeds_never_meet() -> None:
    for seed in (0, 1, 12345):
        bases = {start: segment_seeds(seed, start) for start in (0, 256, 50_000)}
        assert bases[0][0] == seed  # SB3 is seeded with the run's own seed
        assert len({base for _, base in bases.values()}) == 3  # a resume draws new episodes
        for _, base in bases.values():
            assert base >= 2**32  # env i resets with base + i
        assert max(episode_seeds(seed, 1000)) < 2**32


def test_the_run_folder_is_whole_and_its_model_acts_as_evaluated(twist_run: Path) -> None:
    names = {p.name for p in twist_run.iterdir()}
    assert names == {"config.yml", "command.txt", "model.zip", "vecnormalize.pkl", "eval.csv",
                     "checkpoints", "logs"}
    run = RunConfig.read(twist_run)
    assert (run.algo, run.seed, run.timesteps, run.n_envs) == ("ppo", 0, 512, 1)
    assert run.env_config == EnvConfig(action_mode="twist")
    assert run.hyperparameters["n_steps"] == 128
    assert [p.name for p in sorted((twist_run / CHECKPOINTS).iterdir())] == \
        ["steps_000000256", "steps_000000512"]
    rows = eval_rows(twist_run)
    assert list(rows[0]) == list(EVAL_COLUMNS)
    assert [int(r["timesteps"]) for r in rows] == [256, 512]
    assert 0 < float(rows[0]["seconds"]) < float(rows[1]["seconds"])  # training time so far
    for row in rows:
        assert 0.0 <= float(row["success_rate"]) <= 1.0
        assert 1 <= float(row["mean_episode_length"]) <= caster_env.MAX_EPISODE_STEPS
    # The saved policy and statistics are the evaluated ones bit for bit: replaying the held-out
    # episodes gives the last row's returns (to the float32 sums of SB3's VecMonitor).
    agent = load_policy(twist_run / "model.zip", run.env_config)
    env = gym.wrappers.RecordEpisodeStatistics(gym.make(caster_env.ENV_ID,
                                                        config=run.env_config))
    returns, lengths = [], []
    for seed in episode_seeds(run.seed, 2):
        lengths.append(run_episode(agent, env, seed).steps)
        returns.append(env.return_queue[-1])
    assert float(rows[-1]["mean_reward"]) == pytest.approx(np.mean(returns), rel=FLOAT32_SUM)
    assert float(rows[-1]["mean_episode_length"]) == np.mean(lengths)


def test_a_resume_continues_from_the_last_checkpoint(twist_run: Path, tmp_path: Path) -> None:
    killed = tmp_path / "killed"
    shutil.copytree(twist_run, killed)
    # what a kill between the evaluation at 512 and its checkpoint leaves behind
    for path in (killed / "model.zip", killed / "vecnormalize.pkl"):
        path.unlink()
    (killed / CHECKPOINTS / "steps_000000512").rename(killed / CHECKPOINTS / ".partial-x")
    before = eval_rows(killed)
    train(resume=killed, timesteps=768, command="resume", log=quiet)
    rows = eval_rows(killed)
    assert rows[0] == before[0]  # kept: evaluated before the checkpoint at 256
    assert [int(r["timesteps"]) for r in rows] == [256, 512, 768]  # 512 again, from the resume
    seconds = [float(r["seconds"]) for r in rows]
    assert seconds[0] < seconds[1] < seconds[2]  # the resumed segment adds to the first's time
    assert latest_checkpoint(killed)[0] == 768
    assert not list((killed / CHECKPOINTS).glob(".partial-*"))
    assert RunConfig.read(killed).timesteps == 768
    assert (killed / "command.txt").read_text().splitlines()[-1] == "resume"
    assert sorted(p.name for p in (killed / "logs").iterdir()) == \
        ["from_000000000", "from_000000256"]
    assert load_policy(killed / "model.zip", EnvConfig(action_mode="twist")) is not None


def test_the_summary_splits_the_loop_into_rollouts_and_updates(tmp_path: Path,
                                                               tiny_hyperparameters) -> None:
    summary = train(algo="ppo", timesteps=512, hyperparameters=tiny_hyperparameters(tmp_path),
                    out=tmp_path / "run", log=quiet)
    # both parts took time: the rollouts step the env, the updates run between them
    assert 0.0 < summary.rollout_seconds < summary.seconds


def test_a_sac_run_keeps_the_replay_buffer_of_its_newest_checkpoint(tmp_path: Path) -> None:
    hyper = tmp_path / "sac.yaml"
    # one gradient step per 16 env steps: the buffer, not the learning, is under test
    hyper.write_text("default: {learning_starts: 64, buffer_size: 2000, batch_size: 64, "
                     "train_freq: 16, eval_freq: 256, n_eval_episodes: 1, "
                     "checkpoint_freq: 128}")
    out = tmp_path / "run"
    train(algo="sac", timesteps=256, hyperparameters=hyper, out=out, log=quiet)
    buffers = sorted(p.parent.name for p in (out / CHECKPOINTS).glob("*/replay_buffer.pkl"))
    assert buffers == ["steps_000000256"]
    train(resume=out, timesteps=384, log=quiet)
    buffers = sorted(p.parent.name for p in (out / CHECKPOINTS).glob("*/replay_buffer.pkl"))
    assert buffers == ["steps_000000384"]  # one buffer, the newest checkpoint's
    assert [int(r["timesteps"]) for r in eval_rows(out)] == [256, 384]
    with (out / CHECKPOINTS / "steps_000000384" / "replay_buffer.pkl").open("rb") as file:
        assert pickle.load(file).size() == 384  # the resume went on filling the saved buffer


def test_a_resume_keeps_the_run_config(twist_run: Path) -> None:
    cases = [({"algo": "sac"}, "--algo sac"), ({"seed": 3}, "--seed 3"),
             ({"n_envs": 2}, "--n-envs 2"),
             ({"env_config": {"action_mode": "wheels"}}, "--env-config action_mode=wheels"),
             ({"out": twist_run.parent / "elsewhere"}, "--out")]
    for options, message in cases:
        with pytest.raises(ValueError, match=f"{message}.* conflicts with the run's config"):
            train(resume=twist_run, timesteps=1024, log=quiet, **options)
    with pytest.raises(ValueError, match="512 timesteps done already, target 512"):
        train(resume=twist_run, env_config={"action_mode": "twist"}, log=quiet)  # same: fine
    assert RunConfig.read(twist_run).timesteps == 512


def test_bad_options_leave_no_folder(tmp_path: Path, tiny_hyperparameters) -> None:
    hyper = tiny_hyperparameters(tmp_path)
    cases = [({"algo": "dqn"}, "unknown algo 'dqn'"),
             ({"algo": None}, "--algo is required"),
             ({"env_config": {"mas": 3.0}}, "--env-config: unknown config key 'mas'"),
             ({"env_config": {"mass": -1.0}}, "--env-config: mass must lie in"),
             ({"n_envs": 0}, "--n-envs must be an integer >= 1"),
             ({"timesteps": None}, "give --timesteps"),
             ({"resume": tmp_path}, "not a run folder")]
    for options, message in cases:
        settings = {"algo": "ppo", "timesteps": 256, "hyperparameters": hyper,
                    "out": tmp_path / "run", "log": quiet, **options}
        with pytest.raises(ValueError, match=message):
            train(**settings)
        assert not (tmp_path / "run").exists()


def test_a_failure_before_the_first_checkpoint_leaves_no_folder(tmp_path: Path,
                                                               tiny_hyperparameters) -> None:
    def fail_at_the_first_evaluation(line: str) -> None:
        if line.startswith("256 timesteps"):
            raise RuntimeError("stop")

    with pytest.raises(RuntimeError, match="stop"):
        train(algo="ppo", timesteps=512, hyperparameters=tiny_hyperparameters(tmp_path),
              out=tmp_path / "run", log=fail_at_the_first_evaluation)
    assert not (tmp_path / "run").exists()
