"""The CLI as a new user meets it (issue 10): one folder per run, every option's help and default,
one agent name everywhere, the task outcome in summary.json, bad counts and folders named."""

import json

import pytest

import safe_envs
from safe_envs.app.cli import build_parser, main


@pytest.fixture
def short_config(tmp_path):
    cfg = tmp_path / "short.yaml"
    cfg.write_text("dt: 0.001\nhorizon: 0.05\n")
    return str(cfg)


def test_runs_without_out_get_their_own_folder(tmp_path, monkeypatch, capsys, short_config):
    monkeypatch.chdir(tmp_path)
    for _ in range(2):
        assert main(["run", "safe_envs/ShootTheGap-v0", "--filter", "blr", "--config", short_config]) == 0
    folders = sorted((tmp_path / "runs").iterdir())
    assert len(folders) == 2 and all(f.name.startswith("ShootTheGap-v0-blr-") for f in folders)
    assert all((f / "summary.json").exists() for f in folders)
    out = capsys.readouterr().out
    assert all(f"results in runs/{f.name}/" in out for f in folders)


@pytest.mark.parametrize("command", ["run", "reproduce", "train", "config"])
def test_every_option_has_help_and_its_default(command):
    sub = build_parser()._subparsers._group_actions[0].choices[command]
    text = sub.format_help()
    for action in sub._actions:
        if action.option_strings and action.dest != "help":
            assert action.help, f"{command} {action.option_strings} has no help"
            if action.default not in (None, False):
                assert f"default: {action.default}" in " ".join(text.split()), (command, action.dest)
            elif action.default is None:
                assert "default" in action.help, (command, action.dest)
    assert command != "run" or "default: none" in text  # the default filter, which a user does not guess


def test_agent_is_named_as_list_names_it(tmp_path, capsys, short_config):
    assert main(["run", "safe_envs/ShootTheGap-v0", "--config", short_config, "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "agent=zero" in out and "ZeroPolicy" not in out
    assert json.loads((tmp_path / "summary.json").read_text())["agent"] == "zero"


@pytest.mark.parametrize("env_id", safe_envs.env_ids())
def test_summary_reports_the_task_outcome(tmp_path, env_id):
    cfg = tmp_path / "short.yaml"
    cfg.write_text("horizon: 0.05\n")
    assert main(["run", env_id, "--config", str(cfg), "--out", str(tmp_path / "out")]) == 0
    episode = json.loads((tmp_path / "out" / "summary.json").read_text())["episodes"][0]
    assert episode["task"] and all(isinstance(v, bool) for v in episode["task"].values())


@pytest.mark.parametrize(
    "argv, message",
    [
        (["run", "safe_envs/ShootTheGap-v0", "--episodes", "0"], "--episodes"),
        (["run", "safe_envs/ShootTheGap-v0", "--episodes", "-2"], "--episodes"),
        (["reproduce", "stochastic-robot", "--quick", "--trials", "0"], "--trials"),
        (["reproduce", "stochastic-robot", "--quick", "--workers", "0"], "--workers"),
    ],
)
def test_bad_counts_are_named_errors(argv, message, capsys):
    assert main(argv) == 2
    assert message in capsys.readouterr().err


def test_unwritable_out_is_a_named_error(tmp_path, capsys, short_config):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["run", "safe_envs/ShootTheGap-v0", "--config", short_config, "--out", str(blocker / "sub")]) == 2
    assert "cannot create the output folder" in capsys.readouterr().err
