"""``safe-envs train --n-envs K``: the SB3 VecEnv adapter over native vector envs, and what train writes."""

import json
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3.common.vec_env import DummyVecEnv  # noqa: E402

from agents.sb3 import EPISODE_KEYS, _filtered_single_env, _native_vec_env, default_algorithm_options, read_monitor, train  # noqa: E402
from safe_envs.app.cli import main  # noqa: E402
from safe_envs.errors import ConfigError  # noqa: E402

ROBOT = "safe_envs/StochasticRobot-v0"
#: 10-step episodes, so 25 steps cross two autoresets
SHORT = {"dt": 0.01, "horizon": 0.1}
PPO_SMALL = {"n_steps": 64, "batch_size": 32, "n_epochs": 1}


@pytest.mark.parametrize("filter_name", ["none", "s-cbf", "ra-cbf"])
def test_native_adapter_steps_like_a_dummy_vec_env_of_single_filtered_envs(filter_name):
    k = 3
    native = _native_vec_env(ROBOT, filter_name, k, SHORT, None)
    dummy = DummyVecEnv([lambda: _filtered_single_env(ROBOT, filter_name, SHORT, None)] * k)
    native.seed(5)
    dummy.seed(5)
    tol = 0.0 if filter_name == "none" else 1e-9  # batched QP vs the single filter's QP: equal to round-off
    np.testing.assert_allclose(native.reset(), dummy.reset(), rtol=0, atol=tol)
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(25):
        actions = rng.uniform(-1.5, 1.5, size=(k, 2))  # beyond [-1, 1]: the env bounds them, in both
        obs_n, rew_n, done_n, info_n = native.step(actions)
        obs_d, rew_d, done_d, info_d = dummy.step(actions)
        np.testing.assert_array_equal(done_n, done_d)
        np.testing.assert_allclose(obs_n, obs_d, rtol=0, atol=tol)  # after a done: both the next episode's first obs
        np.testing.assert_allclose(rew_n, rew_d, rtol=1e-6, atol=tol)  # SB3 stores rewards as float32
        for i in np.flatnonzero(done_n):
            ends += 1
            np.testing.assert_allclose(info_n[i]["terminal_observation"], info_d[i]["terminal_observation"], rtol=0, atol=tol)
            assert info_n[i]["TimeLimit.truncated"] == info_d[i]["TimeLimit.truncated"] is True
            assert {key: info_n[i][key] for key in EPISODE_KEYS} == {key: info_d[i][key] for key in EPISODE_KEYS}
    assert ends == 2 * k


def test_train_on_the_native_vector_env_writes_the_monitor_and_the_figure(tmp_path):
    run = train(ROBOT, "ra-cbf", "PPO", timesteps=256, seed=0, out=tmp_path, env_kwargs=SHORT, algorithm_options=PPO_SMALL, n_envs=4, progress_bar=False)
    assert run.vec_env == "native" and run.model.exists() and run.figure is not None and run.figure.exists()
    cols = read_monitor(tmp_path / "monitor.csv")
    assert run.episodes == len(cols["r"]) == 256 // 10 - 256 // 10 % 4  # K = 4 episodes end together every 10 steps
    assert np.all(cols["l"] == 10) and cols["steps"][-1] == 10 * run.episodes
    setup = json.loads((tmp_path / "training.json").read_text())
    assert setup["n_envs"] == 4 and setup["vec_env"] == "native" and setup["env_kwargs"] == SHORT


def test_native_is_refused_for_a_filter_without_a_batched_form(tmp_path):
    with pytest.raises(ConfigError, match="no batched form"):
        # c-cbf with ẇ sub-stepped along the env step (substeps > 1) has no batched form on the native PotentialWell env
        train("safe_envs/PotentialWell-v0", "c-cbf", "PPO", timesteps=64, out=tmp_path, env_kwargs={"horizon": 0.1},
              filter_options={"substeps": 2}, n_envs=2, vec_env="native", progress_bar=False)


def test_ppo_keeps_a_2048_step_rollout_whatever_k():
    assert default_algorithm_options("PPO", 1) == {}
    assert default_algorithm_options("PPO", 8) == {"n_steps": 256}
    # K = 3: 2048/3 rounded up to a multiple of the minibatch, so every minibatch is full
    assert default_algorithm_options("PPO", 3) == {"n_steps": 704}
    assert default_algorithm_options("SAC", 8) == {}


def test_cli_train_never_claims_a_file_it_did_not_write(tmp_path, capsys):
    hyper = tmp_path / "ppo.yaml"
    hyper.write_text("n_steps: 32\nbatch_size: 32\nn_epochs: 1\n")
    out = tmp_path / "run"
    # ShootTheGap's default episode is 40 000 steps: 64 steps finish none
    rc = main(["train", "safe_envs/ShootTheGap-v0", "--timesteps", "64", "--out", str(out), "--hyperparams", str(hyper)])
    captured = capsys.readouterr()
    assert rc == 0
    wrote = next(line for line in captured.out.splitlines() if line.startswith("wrote "))
    assert "training.png" not in wrote and not (out / "training.png").exists()
    for name in wrote[len("wrote "):].split(", "):
        assert (tmp_path / "run" / name.split("/")[-1]).exists(), name
    assert "no episode finished" in captured.out
    assert "PPO ShootTheGap-v0 [none]" in captured.err  # the progress bar


def test_cli_train_with_k_envs_reports_steps_per_second(tmp_path, capsys):
    config = tmp_path / "short.yaml"
    config.write_text("dt: 0.01\nhorizon: 0.1\n")
    hyper = tmp_path / "ppo.yaml"
    hyper.write_text("n_steps: 16\nbatch_size: 32\nn_epochs: 1\n")
    rc = main(["train", ROBOT, "--filter", "s-cbf", "--n-envs", "4", "--timesteps", "128", "--config", str(config),
               "--hyperparams", str(hyper), "--out", str(tmp_path / "run")])
    out = capsys.readouterr().out
    assert rc == 0 and "(4 envs, native vec env)" in out and "steps/s" in out
    assert f"wrote {tmp_path / 'run' / 'model.zip'}, {tmp_path / 'run' / 'monitor.csv'}, {tmp_path / 'run' / 'training.png'}" in out


@pytest.mark.parametrize("argv, message", [(["--n-envs", "0"], "--n-envs"), (["--algo", "XYZ"], "XYZ")])
def test_cli_train_bad_options_are_named_errors(tmp_path, capsys, argv, message):
    rc = main(["train", ROBOT, "--timesteps", "8", "--out", str(tmp_path), *argv])
    err = capsys.readouterr().err
    assert rc == 2 and message in err and "Traceback" not in err


def test_core_imports_and_train_fails_clearly_without_torch_or_sb3():
    code = (
        "import sys\n"
        "sys.modules['torch'] = None; sys.modules['stable_baselines3'] = None\n"
        "import gymnasium as gym, safe_envs, wrappers, agents, safe_envs.app.cli\n"
        "from wrappers import make_filter\n"
        "env = make_filter(gym.make('safe_envs/StochasticRobot-v0'), 's-cbf'); env.reset(seed=0); env.step(env.action_space.sample())\n"
        "sys.exit(safe_envs.app.cli.main(['train', 'safe_envs/StochasticRobot-v0', '--timesteps', '8']))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr
    assert "'rl' extra" in proc.stderr and "Traceback" not in proc.stderr
