"""The ``safe-envs`` command line (ARCHITECTURE.md contract): list, run, reproduce, errors."""

import json

import pytest

import safe_envs
from safe_envs.app.cli import main


def test_list_names_everything(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    for name in ("safe_envs/ShootTheGap-v0", "safe_envs/Intersection-v0", "safe_envs/StochasticRobot-v0",
                 "rff-cbf", "ra-cbf", "pro", "fxts-predictor", "intersection-lqr", "shoot-the-gap"):
        assert name in out


def test_run_writes_summary_and_figure(tmp_path, capsys):
    cfg = tmp_path / "short.yaml"
    cfg.write_text("dt: 0.001\nhorizon: 0.2\n")
    code = main(["run", "safe_envs/ShootTheGap-v0", "--filter", "blr", "--episodes", "2", "--seed", "3",
                 "--config", str(cfg), "--out", str(tmp_path / "run")])
    assert code == 0
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["filter"] == "blr" and len(summary["episodes"]) == 2
    assert [e["seed"] for e in summary["episodes"]] == [3, 4]
    assert all(e["steps"] == 200 for e in summary["episodes"])
    assert (tmp_path / "run" / "trajectory.png").stat().st_size > 0


def test_reproduce_quick_writes_results_json(tmp_path, capsys):
    assert main(["reproduce", "shoot-the-gap", "--quick", "--out", str(tmp_path)]) == 0
    payload = json.loads((tmp_path / "results.json").read_text())
    assert set(payload) >= {"study", "trials", "seed", "elapsed_s", "rows"}
    assert payload["study"] == "shoot-the-gap" and payload["rows"]
    assert "Shoot the Gap" in capsys.readouterr().out


def test_a_killed_run_resumes_without_repeating_trials(tmp_path):
    """Drop the last records (as if killed mid-run, with a half-written line): the rerun fills exactly those in."""
    assert main(["reproduce", "intersection", "--quick", "--out", str(tmp_path)]) == 0
    store = tmp_path / "trials.jsonl"
    lines = store.read_text().splitlines()
    store.write_text("\n".join(lines[:10]) + "\n" + lines[10][: len(lines[10]) // 2])
    assert main(["reproduce", "intersection", "--quick", "--out", str(tmp_path)]) == 0
    after = store.read_text().splitlines()
    assert after[:10] == lines[:10]
    again = [json.loads(x) for x in after[11:]]  # after[10] is the half-written line, ignored on load
    keys = [json.dumps(r["key"], sort_keys=True) for r in again]
    assert len(keys) == len(set(keys)) == len(lines) - 10
    assert {json.dumps(json.loads(x)["key"], sort_keys=True) for x in lines[10:]} == set(keys)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["run", "safe_envs/NoSuchEnv-v0"], "NoSuchEnv"),
        (["run", "safe_envs/ShootTheGap-v0", "--filter", "nope"], "unknown filter"),
        (["run", "safe_envs/StochasticRobot-v0", "--filter", "blr"], "regressor"),
        (["reproduce", "no-such-study"], "unknown study"),
        (["run", "safe_envs/ShootTheGap-v0", "--model", "m.zip"], "--agent sb3"),
    ],
)
def test_errors_are_messages_not_tracebacks(argv, message, capsys):
    assert main(argv) == 2
    assert message in capsys.readouterr().err


def test_run_exports_an_animated_gif(tmp_path):
    from PIL import Image

    cfg = tmp_path / "short.yaml"
    cfg.write_text("horizon: 1.0\n")
    assert main(["run", "safe_envs/Intersection-v0", "--filter", "rff-cbf", "--config", str(cfg), "--gif", "--out", str(tmp_path)]) == 0
    with Image.open(tmp_path / "episode.gif") as gif:
        assert gif.n_frames > 5


@pytest.mark.parametrize("env_id", safe_envs.env_ids())
def test_scenario_yaml_mirrors_default_config(env_id, capsys):
    """configs/scenarios/<id>.yaml is `safe-envs config <id>`: every scenario number, in sync with the code."""
    import gymnasium as gym
    import yaml

    from safe_envs.config import configs_dir

    mirror = configs_dir() / "scenarios" / f"{env_id.split('/')[1]}.yaml"
    assert main(["config", env_id]) == 0
    printed = capsys.readouterr().out
    assert printed == mirror.read_text(), f"regenerate {mirror} with `safe-envs config {env_id} > {mirror}`"
    env = gym.make(env_id, config=str(mirror), disable_env_checker=True).unwrapped
    assert type(env).default_config() == yaml.safe_load(printed)
    assert env.config == gym.make(env_id, disable_env_checker=True).unwrapped.config
