"""`train` refuses a training folder that a live run holds (two writers corrupt monitor.csv)."""

import subprocess
import sys

import pytest

from agents.run_lock import LOCK_NAME, training_folder_lock
from safe_envs.errors import ConfigError


def test_lock_is_held_during_the_block_and_released_after(tmp_path):
    with training_folder_lock(tmp_path) as lock:
        assert lock.exists() and lock.name == LOCK_NAME
        with pytest.raises(ConfigError, match="give this run its own --out"):
            # a second holder in another process: simulate by writing a live foreign pid
            other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
            try:
                lock.write_text(str(other.pid))
                with training_folder_lock(tmp_path):
                    pass
            finally:
                other.kill()
                other.wait()
    assert not (tmp_path / LOCK_NAME).exists()


def test_a_stale_lock_of_a_dead_run_is_taken_over(tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (tmp_path / LOCK_NAME).write_text(str(dead.pid))
    with training_folder_lock(tmp_path) as lock:
        assert lock.read_text() != str(dead.pid)
    assert not (tmp_path / LOCK_NAME).exists()


def test_an_unreadable_lock_counts_as_stale(tmp_path):
    (tmp_path / LOCK_NAME).write_text("not a pid")
    with training_folder_lock(tmp_path):
        pass
    assert not (tmp_path / LOCK_NAME).exists()
