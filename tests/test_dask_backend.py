"""``safe-envs reproduce STUDY --backend dask --scheduler ADDRESS``: trials as tasks on a Dask cluster.

The cluster is a ``LocalCluster`` of two in-process workers (threads): the records must equal the
loky backend's record for record, a resumed run must keep every stored record and add only the
missing ones, and every misuse must be a named error.
"""

import json
import sys

import pytest

from safe_envs.app.cli import main
from safe_envs.app.studies.base import reproduce
from safe_envs.errors import ConfigError, UnknownNameError

#: the stochastic-robot quick run, made small: 3 chunks of 40 trials per row, T = 0.2 s (200 steps)
SMALL = {"env": {"horizon": 0.2}, "quick": {"trials": 120, "chunk": 40, "figure_paths": 2}}


@pytest.fixture(scope="module")
def scheduler():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        yield cluster.scheduler_address


def _records(path):
    """The stored records, one per key (the file order is the finishing order, which may differ)."""
    lines = [json.loads(line) for line in path.read_text().splitlines() if line]
    return sorted(lines, key=lambda r: json.dumps(r["key"], sort_keys=True))


def test_dask_records_equal_the_loky_records(tmp_path, scheduler):
    dask = reproduce("stochastic-robot", out_dir=tmp_path / "dask", quick=True, overrides=SMALL, backend="dask", scheduler=scheduler)
    loky = reproduce("stochastic-robot", out_dir=tmp_path / "loky", quick=True, overrides=SMALL, workers=2)
    on_dask, on_loky = _records(tmp_path / "dask" / "trials.jsonl"), _records(tmp_path / "loky" / "trials.jsonl")
    assert len(on_dask) == 4 * 3  # 4 rows × 3 chunks, each stored once
    assert on_dask == on_loky
    assert dask.rows == loky.rows and dask.table == loky.table


def test_dask_run_resumes_from_the_stored_records(tmp_path, scheduler):
    out = tmp_path / "run"
    first = dict(SMALL, quick={**SMALL["quick"], "trials": 80})  # 2 of the 3 chunks per row
    reproduce("stochastic-robot", out_dir=out, quick=True, overrides=first, backend="dask", scheduler=scheduler)
    stored = (out / "trials.jsonl").read_text().splitlines()
    assert len(stored) == 4 * 2
    reproduce("stochastic-robot", out_dir=out, quick=True, overrides=SMALL, backend="dask", scheduler=scheduler)
    lines = (out / "trials.jsonl").read_text().splitlines()
    assert lines[: len(stored)] == stored  # the earlier records are kept as written, never rerun
    assert len(lines) == 4 * 3 and len({json.dumps(json.loads(x)["key"], sort_keys=True) for x in lines}) == 4 * 3


def test_cli_runs_a_study_on_the_cluster(tmp_path, scheduler, capsys, monkeypatch):
    from safe_envs.app.studies import base

    # the CLI has no --override: hand its reproduce() call the small configuration
    real = base.reproduce
    monkeypatch.setattr(base, "reproduce", lambda *a, **k: real(*a, **k, overrides=SMALL))
    rc = main(["reproduce", "stochastic-robot", "--quick", "--out", str(tmp_path), "--backend", "dask", "--scheduler", scheduler])
    assert rc == 0
    assert "Table 5.1" in capsys.readouterr().out
    assert len(_records(tmp_path / "trials.jsonl")) == 12


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--backend", "dask"], "--scheduler"),
        (["--backend", "loky", "--scheduler", "tcp://127.0.0.1:8786"], "--backend dask"),
        (["--backend", "dask", "--scheduler", "tcp://127.0.0.1:8786", "--workers", "2"], "--workers"),
    ],
)
def test_cli_misuse_is_a_named_error(tmp_path, capsys, argv, message):
    rc = main(["reproduce", "stochastic-robot", "--quick", "--out", str(tmp_path), *argv])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("safe-envs: error:") and message in err
    assert "Traceback" not in err


def test_dask_without_the_extra_is_a_named_error(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed now raises ImportError
    with pytest.raises(ConfigError, match=r"'dask' extra"):
        reproduce("stochastic-robot", out_dir=tmp_path, quick=True, backend="dask", scheduler="tcp://127.0.0.1:8786")


def test_unreachable_scheduler_is_a_named_error(tmp_path, monkeypatch):
    pytest.importorskip("distributed")
    from safe_envs.app.studies import dask_backend

    monkeypatch.setattr(dask_backend, "CONNECT_TIMEOUT_S", 1.0)
    with pytest.raises(ConfigError, match="cannot connect to the Dask scheduler"):
        reproduce("stochastic-robot", out_dir=tmp_path, quick=True, backend="dask", scheduler="tcp://127.0.0.1:9")


def test_unknown_backend_is_a_named_error(tmp_path):
    with pytest.raises(UnknownNameError, match="loky, dask"):
        reproduce("stochastic-robot", out_dir=tmp_path, quick=True, backend="ray")


def _needs_a_missing_module(key):
    raise ModuleNotFoundError("No module named 'safe_envs_missing'", name="safe_envs_missing")


def test_a_cluster_without_the_package_is_a_named_error(tmp_path, scheduler):
    from safe_envs.app.studies.base import TrialStore, run_trials, trial_backend

    with trial_backend("dask", scheduler), pytest.raises(ConfigError, match="cannot import 'safe_envs_missing'.*same safe-envs"):
        run_trials([{"i": 0}], _needs_a_missing_module, TrialStore(tmp_path / "t.jsonl"))


def test_a_one_row_config_runs_only_that_row(tmp_path, scheduler):
    """configs/stochastic-robot-racbf-row1.yaml (the 10⁶-trial row of docs/scale.md) selects Table 5.2's
    ρ_d = 0.010 row alone, with that row's keys in the default study (cbf, row index, options)."""
    one = reproduce("stochastic-robot", out_dir=tmp_path / "one", quick=True, config_path="configs/stochastic-robot-racbf-row1.yaml",
                    overrides=SMALL, backend="dask", scheduler=scheduler)
    assert [(r["cbf"], r["theoretical_rho"]) for r in one.rows] == [("ra-cbf", 0.01)]
    assert "Table 5.2" in one.table and "Table 5.1" not in one.table  # no empty Table 5.1
    records = _records(tmp_path / "one" / "trials.jsonl")
    assert len(records) == 3 and {r["key"]["cbf"] for r in records} == {"ra-cbf"} and {r["key"]["row"] for r in records} == {0}
    every = reproduce("stochastic-robot", out_dir=tmp_path / "all", quick=True, overrides=SMALL, workers=1)
    same = [r for r in _records(tmp_path / "all" / "trials.jsonl") if r["key"]["cbf"] == "ra-cbf" and r["key"]["row"] == 0]
    assert [r["max_barrier"] for r in same] == [r["max_barrier"] for r in records]  # the same trials as in the full study
    assert every.rows[2]["measured_rho"] == one.rows[0]["measured_rho"]
