"""DD-KM is a deterministic function of its data (wrappers/estimators/data_driven_koopman.py, (4.27)).

scipy's ``logm`` chooses its square roots and Padé degree from randomized 1-norm estimates drawn from
numpy's legacy global generator, so before :func:`reproducible_logm` the same window could give different
generators from call to call, and two same-seed DD-KM runs diverged. Checked here: 200 fits of one window
with the global generator in 200 different states (a real window on which plain logm gives one of two
results), the same fits in subprocesses with OpenBLAS on one thread and on its default thread count, and
(slow) same-seed closed loops of 1300 steps in this process and in both kinds of subprocess.
"""

import hashlib
import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import scipy.linalg

import safe_envs  # noqa: F401  (registers the ids)
from safe_envs.app.studies.koopman import ENV_ID, simulate
from wrappers import make_filter
from wrappers.estimators.data_driven_koopman import DataDrivenKoopmanMatrix, generator_from_matrix, koopman_matrix

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "ddkm_window.npy"
EPISODE_STEPS = 1300
OPTIONS = {"estimator_options": {"refit_every": 10}}  # the study's (configs/koopman.yaml)


def window() -> tuple[np.ndarray, np.ndarray]:
    """(P_X, P_Y) of a real DD-KM window: the 501 lifted samples (sinusoid basis, 16 observables) the
    study's dd-km run (seed 0, refit every 10 steps) held at its fit of step 1280, saved in
    tests/data/ddkm_window.npy. On this window scipy's logm returns one of two results depending on the
    global generator's state (measured: 141 / 59 of 200 seeds)."""
    P = np.load(DATA)
    return P[:-1], P[1:]


def fit_digests(count: int) -> list[str]:
    """SHA-256 of the DD-KM generator fitted ``count`` times on :func:`window`, numpy's global generator
    seeded differently before each fit (as any other user of np.random would leave it)."""
    PX, PY = window()
    out = []
    for k in range(count):
        np.random.seed(1000 + k)
        L = generator_from_matrix(koopman_matrix(PX, PY), 1e-3)
        out.append(hashlib.sha256(L.tobytes()).hexdigest())
    return out


def episode_digest(global_seed: int) -> str:
    """SHA-256 of the study's dd-km closed loop (seed 0, refit every 10 steps) over EPISODE_STEPS steps
    (through its fit on :func:`window` at step 1280): states, inputs and the final L̂."""
    np.random.seed(global_seed)
    env = make_filter(gym.make(ENV_ID, disable_env_checker=True, horizon=EPISODE_STEPS * 1e-3), "dd-km", **OPTIONS)
    run = simulate(env, 0)
    assert len(run["u"]) == EPISODE_STEPS
    assert isinstance(run["estimator"], DataDrivenKoopmanMatrix) and np.abs(run["estimator"].generator).max() > 0
    digest = hashlib.sha256(run["states"].tobytes())
    digest.update(run["u"].tobytes())
    digest.update(run["estimator"].generator.tobytes())
    return digest.hexdigest()


def test_the_window_exercises_scipys_randomized_norm_estimates():
    """Guard: plain scipy logm on this window depends on np.random (else the tests below prove little)."""
    U = koopman_matrix(*window())
    results = set()
    for seed in range(40):
        np.random.seed(seed)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "logm result may be inaccurate"
            results.add(scipy.linalg.logm(U).tobytes())
    assert len(results) > 1


def test_repeated_fits_are_bit_identical_and_leave_np_random_alone():
    digests = fit_digests(200)
    assert len(set(digests)) == 1
    np.random.seed(7)
    before = np.random.get_state()
    PX, PY = window()
    generator_from_matrix(koopman_matrix(PX, PY), 1e-3)
    after = np.random.get_state()
    np.testing.assert_array_equal(before[1], after[1])  # the Mersenne Twister's key
    assert before[0] == after[0] and before[2:] == after[2:]  # name, position, cached Gaussian


_CHILD = f"""
import json, sys
sys.path.insert(0, {str(ROOT / "tests")!r})
from test_koopman_determinism import episode_digest, fit_digests
digests = fit_digests(50)
print(json.dumps({{"fits": sorted(set(digests)), "episode": episode_digest(3) if sys.argv[1] == "episode" else None}}))
"""


def _child(threads: str | None, what: str) -> dict:
    """The digests in a fresh process (its global generator seeded from OS entropy) with OpenBLAS on
    ``threads`` threads, or on its default (one per core) for None."""
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    env["PYTHONPATH"] = str(ROOT)
    if threads is not None:
        env["OPENBLAS_NUM_THREADS"] = env["OMP_NUM_THREADS"] = threads
    out = subprocess.run([sys.executable, "-c", _CHILD, what], cwd=ROOT, env=env, capture_output=True, text=True, timeout=900, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_fits_agree_across_thread_settings():
    """OPENBLAS_NUM_THREADS=1 and unset: 50 fits each, one result, the same bits as in this process."""
    one, default = _child("1", "fits"), _child(None, "fits")
    assert one["fits"] == default["fits"] == fit_digests(1)


@pytest.mark.slow
def test_same_seed_ddkm_episodes_are_identical_across_processes_and_thread_settings():
    """Two same-seed DD-KM closed loops of 1300 steps in this process (np.random seeded 1 and 2 before them)
    and one each in fresh processes with OPENBLAS_NUM_THREADS=1 and unset: one trajectory (≈ 1.5 s CPU each).
    This loop's fit at step 1280 is :func:`window`, where plain logm depends on np.random. The end-to-end
    check only: with plain logm, 16 global seeds happened to give one 1300-step loop too (that path does not
    pass a sensitive window), so the fit tests above are the ones that fail without the fix."""
    here = episode_digest(1)
    assert episode_digest(2) == here
    assert _child("1", "episode")["episode"] == _child(None, "episode")["episode"] == here
