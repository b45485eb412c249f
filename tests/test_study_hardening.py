"""Study machinery hardening (issue 10): records keyed by the configuration's hash, SeedSequence
trial seeds, quick runs in their own folder, wrong records skipped, bad counts and folders named,
loky workers shut down on SIGINT/SIGTERM."""

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from safe_envs.app.studies import base
from safe_envs.app.studies.base import TrialStore, config_fingerprint, reproduce, run_trials, trial_seed
from safe_envs.errors import ConfigError

SMALL = {"scbf_rows": [{"alpha": 0.1, "beta": 0.01}], "racbf_rows": [], "quick": {"trials": 40, "chunk": 20, "figure_paths": 2}}


def _square(key):
    return {"y": key["x"] ** 2}


def test_records_of_another_configuration_are_refused(tmp_path):
    """Rerunning into the same --out with a changed config never reuses (or mixes) the old trials."""
    reproduce("stochastic-robot", out_dir=tmp_path, quick=True, overrides=SMALL)
    with pytest.raises(ConfigError, match="another configuration"):
        reproduce("stochastic-robot", out_dir=tmp_path, quick=True, overrides={**SMALL, "nominal_gain": 3.0})
    with pytest.raises(ConfigError, match="another configuration"):
        reproduce("stochastic-robot", out_dir=tmp_path, quick=True, overrides=SMALL, seed=1)
    # the same configuration resumes
    reproduce("stochastic-robot", out_dir=tmp_path, quick=True, overrides=SMALL)


def test_fingerprint_covers_every_config_value_seed_and_version(monkeypatch):
    cfg = {"env": {"safe_radius": 1.0}, "filters": {}, "stop_on_infeasible": True, "trials": 5}
    fp = config_fingerprint(cfg, 0)
    assert config_fingerprint({**cfg, "trials": 50}, 0) == fp  # more trials extend the same run
    assert config_fingerprint({**cfg, "env": {"safe_radius": 1.5}}, 0) != fp
    assert config_fingerprint({**cfg, "stop_on_infeasible": False}, 0) != fp
    assert config_fingerprint(cfg, 1) != fp
    monkeypatch.setattr("safe_envs.__version__", "9.9.9")
    assert config_fingerprint(cfg, 0) != fp


def test_consecutive_seeds_share_no_trial():
    """seed + i gave --seed 1 all but one trial of --seed 0; SeedSequence children share none."""
    a = {trial_seed(0, i) for i in range(2000)}
    b = {trial_seed(1, i) for i in range(2000)}
    assert len(a) == len(b) == 2000 and not a & b
    assert trial_seed(0, 1) != trial_seed(1, 0)


def test_valid_json_but_wrong_records_are_skipped_with_a_warning(tmp_path):
    path = tmp_path / "trials.jsonl"
    store = TrialStore(path, "abc")
    run_trials([{"x": 1}, {"x": 2}], _square, store)
    lines = path.read_text().splitlines()
    path.write_text("\n".join(["null", '{"foo": 1}', "[1, 2]", lines[0], '{"key": 3}']) + "\n")
    with pytest.warns(UserWarning, match="skipped 4"):
        store = TrialStore(path, "abc")
    assert store.has({"x": 1}) and not store.has({"x": 2})
    assert [r["y"] for r in run_trials([{"x": 1}, {"x": 2}], _square, store)] == [1, 4]


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"trials": 0}, "--trials"),
        ({"trials": -3}, "--trials"),
        ({"workers": 0}, "--workers"),
        ({"workers": -1}, "--workers"),
        ({"seed": -1}, "--seed"),
    ],
)
def test_bad_counts_are_config_errors(tmp_path, kwargs, message):
    with pytest.raises(ConfigError, match=message):
        reproduce("stochastic-robot", out_dir=tmp_path, quick=True, **kwargs)


def test_unwritable_out_is_a_config_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(ConfigError, match="cannot create the output folder"):
        reproduce("stochastic-robot", out_dir=blocker / "sub", quick=True)


def test_study_yaml_without_trials_is_a_config_error(tmp_path):
    packaged = (base.configs_dir() / "stochastic-robot.yaml").read_text()
    cfg = tmp_path / "no_trials.yaml"
    cfg.write_text("\n".join(line for line in packaged.splitlines() if not line.startswith("trials:")))
    with pytest.raises(ConfigError, match="trials"):
        reproduce("stochastic-robot", out_dir=tmp_path / "out", quick=True, config_path=cfg)
    bad = tmp_path / "bad_gain.yaml"
    bad.write_text(packaged.replace("nominal_gain: 2.0", "nominal_gain: abc"))
    with pytest.raises(ConfigError, match="nominal_gain"):
        reproduce("stochastic-robot", out_dir=tmp_path / "out2", quick=True, config_path=bad)


def test_quick_runs_have_their_own_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    reproduce("stochastic-robot", quick=True, overrides=SMALL)
    assert (tmp_path / "results" / "stochastic-robot-quick" / "results.json").exists()
    assert not (tmp_path / "results" / "stochastic-robot").exists()


_SLOW_TRIALS = textwrap.dedent(
    """
    import sys, time
    sys.path.insert(0, {root!r})
    from safe_envs.app.studies.base import TrialStore, run_trials

    def slow(key):
        time.sleep(60)
        return {{}}

    if __name__ == "__main__":
        run_trials([{{"i": i}} for i in range(4)], slow, TrialStore({path!r}), workers=2)
    """
)


def _children(pid):
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True).stdout
    return [int(p) for p in out.split()]


def _cmdline(pid):
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace")
    except OSError:  # the process is gone
        return ""


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = subprocess.run(["ps", "-o", "stat=", "-p", str(pid)], capture_output=True, text=True).stdout.strip()
    return bool(stat) and not stat.startswith("Z")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_killed_parallel_run_shuts_its_workers_down(tmp_path, sig):
    script = tmp_path / "slow.py"
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    script.write_text(_SLOW_TRIALS.format(root=root, path=str(tmp_path / "t.jsonl")))
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    workers = []
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and len(workers) < 2:
            time.sleep(0.5)
            # loky's workers are children of the main process (a resource tracker may be too)
            workers = [p for p in _children(proc.pid) if "loky" in _cmdline(p)]
        assert len(workers) >= 2, "the loky workers did not start"
        proc.send_signal(sig)
        # generous: under a loaded 2-core VM the shutdown takes tens of seconds; what is tested is that it
        # happens (the trials sleep 60 s each: a run that ignored the signal would take 120 s)
        proc.wait(timeout=90)
    finally:  # a failed run must not outlive the test (its Popen would warn in a later test)
        if proc.poll() is None:
            proc.kill()
            proc.wait()
            for pid in workers:
                if _alive(pid):
                    os.kill(pid, signal.SIGKILL)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and any(_alive(p) for p in workers):
        time.sleep(0.3)
    assert not any(_alive(p) for p in workers), "loky workers outlived the killed run"
