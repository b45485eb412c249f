"""``python -m agents.learning_curves``: several training runs' monitors in one figure (no SB3 needed)."""

import json

import pytest

from agents.learning_curves import main
from agents.sb3 import plot_training, read_monitor
from safe_envs.errors import ConfigError

HEADER = '#{"t_start": 0.0, "env_id": "x"}\nr,l,t,episode_cost,episode_interventions,episode_infeasible_steps\n'


def _run(folder, filter_name, rows):
    folder.mkdir()
    (folder / "training.json").write_text(json.dumps({"filter": filter_name}))
    (folder / "monitor.csv").write_text(HEADER + "".join(f"{r},{n},0.1,{c},{i},0\n" for r, n, c, i in rows))
    return folder


def test_curves_of_two_runs_and_their_summaries(tmp_path, capsys):
    bare = _run(tmp_path / "bare", "none", [(-3.0, 100, 10, 0), (-2.0, 100, 50, 0), (-1.0, 100, 90, 0)])
    safe = _run(tmp_path / "safe", "cbf", [(-3.0, 100, 0, 90), (-2.5, 100, 0, 95), (-2.0, 100, 0, 99)])
    assert main([str(bare), str(safe), "--out", str(tmp_path / "c.png"), "--window", "2"]) == 0
    out = capsys.readouterr().out
    assert (tmp_path / "c.png").exists()
    assert "none: 3 episodes, 300 steps; first/last 2 episodes: return -2.500 → -1.500, cost 30.00 → 70.00" in out
    assert "cbf: 3 episodes, 300 steps" in out and "interventions 92.5 → 97.0" in out


def test_an_empty_monitor_draws_nothing(tmp_path):
    empty = _run(tmp_path / "empty", "none", [])
    assert len(read_monitor(empty / "monitor.csv")["r"]) == 0
    assert plot_training(empty / "monitor.csv", tmp_path / "t.png") is None and not (tmp_path / "t.png").exists()
    with pytest.raises(ConfigError, match="no finished episode"):
        main([str(empty), "--out", str(tmp_path / "c.png")])
