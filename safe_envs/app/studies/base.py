"""Shared machinery of the thesis study reproductions.

A study is a function ``run(ctx: StudyContext) -> StudyResult``. This module gives it

* :class:`TrialStore` — per-trial records appended to ``DIR/trials.jsonl`` as they finish, so a
  killed run resumes without losing or repeating trials;
* :func:`run_trials` — runs the missing trials (in parallel through joblib/loky with ``--workers``,
  or as tasks on a Dask cluster with ``--backend dask``), with a tqdm progress bar, appending each
  record as it arrives;
* :func:`format_table` — a plain-text table shaped like the thesis's;
* :func:`reproduce` — loads ``configs/STUDY.yaml``, runs the study, prints its table and writes
  ``DIR/results.json`` = {"study", "trials", "seed", "elapsed_s", "rows"} (ARCHITECTURE.md).
"""

from __future__ import annotations

import contextlib
import contextvars
import functools
import hashlib
import json
import math
import signal
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from safe_envs.config import configs_dir, load_yaml, merge_config
from safe_envs.config_schema import Rule, validate_config
from safe_envs.errors import ConfigError, UnknownNameError
from safe_envs.registry import Registry

#: study name → its ``run(ctx) -> StudyResult`` (``safe-envs reproduce NAME``)
STUDIES = Registry("study")
STUDIES.register("shoot-the-gap", "safe_envs.app.studies.shoot_the_gap:run", "§3.4.1, Figs 3.1–3.4: 7 controllers × 2 regressors + robustness sweep")
STUDIES.register("intersection", "safe_envs.app.studies.intersection:run", "Tables 2.1–2.2, Figs 2.3–2.4: 0-CBF, FF-CBF, RFF-CBF × straight, left turn")
STUDIES.register("stochastic-robot", "safe_envs.app.studies.stochastic_robot:run", "Tables 5.1–5.2, Figs 5.1–5.2: S-CBF and RA-CBF rows")
STUDIES.register("potential-well", "safe_envs.app.studies.potential_well:run", "§6.4.1.1, Figs 6.3–6.4: C-CBF, γ ∈ {0.01, 0.1, 1} × θ ∈ {0, π}")
STUDIES.register("reach-avoid", "safe_envs.app.studies.reach_avoid:run", "§6.4.1.2, Figs 6.5–6.8: C-CBF vs HO-CBF-1…4 vs E-CBF-1…4")
STUDIES.register("highway-merge", "safe_envs.app.studies.highway_merge:run", "Tables 5.3–5.5, Figs 5.3–5.5: cascaded RA-CBF highway merge, ρ ≤ 0.01 and ρ ≤ 0.12")
STUDIES.register("quadrotor", "safe_envs.app.studies.quadrotor:run", "§3.4.2, §4.4.1, Figs 3.5–3.8: SP-CW, 0-CW, SP-WG and the robust baseline")
STUDIES.register("warehouse", "safe_envs.app.studies.warehouse:run", "§6.4.2.1, Figs 6.9–6.13: nominal scene + Monte Carlo, non-communicating C-CBF")
STUDIES.register("intersection-author", "safe_envs.app.studies.intersection:run", "Tables 2.1–2.2 as the author's code computed them (configs/intersection-author.yaml)")
STUDIES.register("intersection-ablation", "safe_envs.app.studies.intersection_ablation:run", "the intersection study with one author-code setting switched on per row")
STUDIES.register("koopman", "safe_envs.app.studies.koopman:run", "§4.4.2, Figs 4.1–4.4: nominal, DD-KM, DD-KG, naive, robust, robust-adaptive Koopman CBFs")


@dataclass
class StudyContext:
    name: str
    config: dict[str, Any]
    out_dir: Path
    trials: int | None  # --trials override (None: the config's number)
    seed: int
    workers: int
    quick: bool
    #: hash of the complete resolved configuration + seed + package version (:func:`config_fingerprint`)
    fingerprint: str = ""

    def n_trials(self, default: int) -> int:
        """The trial count: --trials if given, else the config's (or its quick value)."""
        if self.trials is not None:
            return int(self.trials)
        return int(default)

    def trial_store(self, filename: str) -> "TrialStore":
        """The store ``out_dir/filename`` holding only records of this configuration."""
        return TrialStore(self.out_dir / filename, self.fingerprint)


def trial_seed(seed: int, trial: int) -> int:
    """The integer seed of trial ``trial``: the trial-th child of ``SeedSequence(seed).spawn``.

    Children of different roots share no stream (unlike seed + i, where --seed 1 reused all but
    one trial of --seed 0); the 64-bit state makes two trials' seeds collide with probability ~2⁻⁶⁴.
    """
    child = np.random.SeedSequence(int(seed), spawn_key=(int(trial),))
    return int(child.generate_state(1, np.uint64)[0])


def config_fingerprint(config: dict[str, Any], seed: int) -> str:
    """sha256 of the resolved study config (without the trial count, which only extends a run), the
    seed and the package version: the key that says which run a stored record belongs to."""
    from safe_envs import __version__

    relevant = {k: v for k, v in config.items() if k not in ("trials", "quick")}
    text = json.dumps({"config": relevant, "seed": int(seed), "version": __version__}, sort_keys=True, default=_json_default)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass
class StudyResult:
    rows: list[dict[str, Any]]
    table: str
    trials: int
    figures: list[Path] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)


def _key(key: dict[str, Any]) -> str:
    return json.dumps(key, sort_keys=True)


class TrialStore:
    """Append-only JSON-lines store of per-trial records keyed by their identifying fields.

    Every record carries the ``config_hash`` of the run that wrote it. Opening a file that holds
    records of another configuration raises :class:`ConfigError` (a resume never mixes runs). A
    line cut short by a kill is skipped; valid JSON that is not a record (``null``, ``{"foo": 1}``)
    is skipped with a warning; either way its trial runs again.
    """

    def __init__(self, path: Path, fingerprint: str = "") -> None:
        self.path = Path(path)
        self.fingerprint = fingerprint
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"cannot create the output folder {self.path.parent}: {exc}") from exc
        self.records: dict[str, dict] = {}
        if self.path.exists():
            text = self.path.read_text()
            if text and not text.endswith("\n"):
                # a run killed mid-write left half a line: end it, so the next record starts on its own line
                with self.path.open("a") as fh:
                    fh.write("\n")
            skipped = 0
            for line in text.splitlines():
                line = line.strip()
                if not line:
                    continue
                try:
                    rec = json.loads(line)
                except json.JSONDecodeError:
                    continue  # a line cut short by a kill (expected): that trial simply runs again
                if not (isinstance(rec, dict) and isinstance(rec.get("key"), dict)):
                    skipped += 1  # valid JSON, but not a record: someone edited the file
                    continue
                if rec.get("config_hash", "") != fingerprint:
                    raise ConfigError(
                        f"{self.path} holds trials of another configuration (config hash {rec.get('config_hash')!r}, "
                        f"this run {fingerprint!r}: a changed config, seed or package version); "
                        "pass another --out, or delete the file to start over"
                    )
                self.records[_key(rec["key"])] = rec
            if skipped:
                warnings.warn(f"{self.path}: skipped {skipped} line(s) that are not trial records; those trials run again", stacklevel=2)
        try:
            with self.path.open("a"):
                pass
        except OSError as exc:
            raise ConfigError(f"cannot write trial records to {self.path}: {exc}") from exc

    def has(self, key: dict) -> bool:
        return _key(key) in self.records

    def get(self, key: dict) -> dict:
        return self.records[_key(key)]

    def append(self, record: dict) -> None:
        record = {**record, "config_hash": self.fingerprint}
        self.records[_key(record["key"])] = record
        with self.path.open("a") as fh:
            fh.write(json.dumps(record, default=_json_default) + "\n")
            fh.flush()


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serializable: {type(obj).__name__}")


#: where trials run: ``loky`` (this machine, ``--workers`` processes) or ``dask`` (a cluster, ``--scheduler``)
BACKENDS = ("loky", "dask")

#: the Dask backend of the :func:`reproduce` call in progress (None: loky/serial by ``workers``); a
#: context variable so that every study's ``run_trials`` call follows ``--backend`` without each study
#: threading it through
_ACTIVE_BACKEND: contextvars.ContextVar = contextvars.ContextVar("safe_envs_trial_backend", default=None)


@contextlib.contextmanager
def trial_backend(backend: str = "loky", scheduler: str | None = None, workers: int = 1):
    """Run the enclosed studies' trials on ``backend``: ``"loky"`` (nothing changes: ``workers``
    processes here) or ``"dask"`` (tasks on the cluster whose scheduler is at ``scheduler``)."""
    if backend not in BACKENDS:
        raise UnknownNameError(f"unknown backend {backend!r}; available: {', '.join(BACKENDS)}")
    if backend == "loky":
        if scheduler is not None:
            raise ConfigError("--scheduler is the address of a Dask scheduler: use it with --backend dask")
        yield None
        return
    if workers != 1:
        raise ConfigError("--workers sets this machine's loky processes; with --backend dask the cluster's workers run the trials (drop --workers)")
    from safe_envs.app.studies.dask_backend import DaskBackend

    dask = DaskBackend(scheduler)
    token = _ACTIVE_BACKEND.set(dask)
    try:
        yield dask
    finally:
        _ACTIVE_BACKEND.reset(token)
        dask.close()


def run_trials(
    keys: Sequence[dict],
    trial_fn: Callable[[dict], dict],
    store: TrialStore,
    workers: int = 1,
    desc: str = "trials",
    unit: str = "trial",
) -> list[dict]:
    """Run ``trial_fn(key) -> result`` for every key not yet in ``store``; return all records in key order.

    ``trial_fn`` must be a module-level function (joblib and Dask pickle it for worker processes).
    Each record is ``{"key": key, **result}``. Under :func:`trial_backend` ``"dask"`` the trials run
    on the cluster and ``workers`` is not used.
    """
    from tqdm.auto import tqdm

    todo = [k for k in keys if not store.has(k)]
    if todo:
        bar = tqdm(total=len(keys), initial=len(keys) - len(todo), desc=desc, unit=unit)
        dask = _ACTIVE_BACKEND.get()
        if dask is not None:
            for record in dask.map_unordered(functools.partial(_keyed, trial_fn), todo):
                store.append(record)
                bar.update(1)
        elif workers > 1:
            with _workers_stopped_on_signal():
                from joblib import Parallel, delayed

                results = Parallel(n_jobs=workers, return_as="generator_unordered")(
                    delayed(_keyed)(trial_fn, k) for k in todo
                )
                for record in results:
                    store.append(record)
                    bar.update(1)
        else:
            for record in (_keyed(trial_fn, k) for k in todo):
                store.append(record)
                bar.update(1)
        bar.close()
    return [store.get(k) for k in keys]


class _workers_stopped_on_signal:
    """While parallel trials run, SIGINT and SIGTERM kill the loky worker processes and then raise
    KeyboardInterrupt (else the workers run on for minutes). The workers are killed in the handler itself,
    before the interrupt is raised, so that the run ends wherever the interrupt lands: once in CI a run sent
    SIGINT inside joblib's dispatch went on to finish its trials (tests/test_study_hardening.py); with its
    workers dead, joblib has nothing left to wait on and raises."""

    _SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __enter__(self):
        self._previous = {}
        try:
            for sig in self._SIGNALS:
                self._previous[sig] = signal.signal(sig, _kill_workers_and_interrupt)
        except ValueError:  # not the main thread: signals cannot be handled here
            pass
        return self

    def __exit__(self, exc_type, exc, tb):
        for sig, previous in self._previous.items():
            signal.signal(sig, previous)
        if exc_type is not None and issubclass(exc_type, (KeyboardInterrupt, SystemExit)):
            from joblib.externals.loky import get_reusable_executor

            get_reusable_executor().shutdown(wait=False, kill_workers=True)
        return False


def _kill_workers_and_interrupt(signum, frame):
    import multiprocessing

    for child in multiprocessing.active_children():
        if type(child).__module__.startswith("joblib.externals.loky"):
            child.kill()
    raise KeyboardInterrupt(f"signal {signum}")


def _keyed(trial_fn, key):
    return {"key": key, **trial_fn(key)}


def proportion_ci95(successes: int, n: int) -> tuple[float, float]:
    """Wilson score 95% interval for a binomial proportion."""
    if n == 0:
        return (float("nan"), float("nan"))
    z = 1.959963984540054
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # at p = 0 (or 1) the interval's end is exactly 0 (1); the formula leaves rounding residue
    lower = 0.0 if successes == 0 else max(0.0, centre - half)
    upper = 1.0 if successes == n else min(1.0, centre + half)
    return (lower, upper)


def format_table(rows: Iterable[dict], columns: Sequence[tuple[str, str, str]], title: str = "") -> str:
    """Columns are (key, header, format spec); None values print as '–'."""
    rows = list(rows)
    cells = [[h for _, h, _ in columns]]
    for row in rows:
        line = []
        for key, _, fmt in columns:
            v = row.get(key)
            if v is None or (isinstance(v, float) and math.isnan(v)):
                line.append("–")
            elif isinstance(v, bool):
                line.append("yes" if v else "no")
            else:
                line.append(format(v, fmt))
        cells.append(line)
    widths = [max(len(r[i]) for r in cells) for i in range(len(columns))]
    sep = "  ".join("-" * w for w in widths)
    out = [title] if title else []
    out.append("  ".join(c.ljust(w) for c, w in zip(cells[0], widths)))
    out.append(sep)
    out += ["  ".join(c.ljust(w) for c, w in zip(r, widths)) for r in cells[1:]]
    return "\n".join(out)


def load_study_config(name: str, path: str | Path | None = None) -> dict[str, Any]:
    """The study's YAML (the packaged ``configs/NAME.yaml`` unless ``path``), checked against the
    packaged file: every key it has must be there, with a value of the same kind (config_schema)."""
    packaged_path = configs_dir() / f"{name}.yaml"
    cfg = load_yaml(path if path is not None else packaged_path)
    if cfg.get("study", name) != name:
        raise ConfigError(f"config is for study {cfg.get('study')!r}, not {name!r}")
    if path is not None:
        packaged = load_yaml(packaged_path)
        missing = sorted(set(packaged) - set(cfg) - {"quick"})
        if missing:
            raise ConfigError(f"study config {path} lacks {missing} (see the packaged {packaged_path})")
        validate_config(cfg, packaged, STUDY_RULES, where=name)
    return cfg


#: the numbers every study config must get right (the rest is inferred from the packaged YAML)
STUDY_RULES = {"seed": Rule("integer", minimum=0), "trials": Rule("integer", minimum=1)}


def _check_count(value, what: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ConfigError(f"{what} must be an integer ≥ {minimum}, got {value!r}")
    return int(value)


def reproduce(
    name: str,
    out_dir: str | Path | None = None,
    trials: int | None = None,
    seed: int | None = None,
    workers: int = 1,
    quick: bool = False,
    config_path: str | Path | None = None,
    overrides: dict | None = None,
    backend: str = "loky",
    scheduler: str | None = None,
) -> StudyResult:
    """Run study ``name`` and write ``out_dir/results.json``; returns the result. ``backend``:
    ``"loky"`` (``workers`` processes here) or ``"dask"`` (tasks on the cluster at ``scheduler``)."""
    run = STUDIES.load(name)
    if trials is not None:
        _check_count(trials, "--trials", 1)
    workers = _check_count(workers, "--workers", 1)
    config = load_study_config(name, config_path)
    if overrides:
        config = merge_config(config, overrides, where=f"{name} study config")
    if quick:
        config = merge_config(config, config.get("quick", {}), where=f"{name}.quick")
    seed = _check_count(config.get("seed", 0) if seed is None else seed, "--seed", 0)
    # a quick run never lands in (and never overwrites) the full run's folder
    out = Path(out_dir if out_dir is not None else Path("results") / (f"{name}-quick" if quick else name))
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot create the output folder {out}: {exc}") from exc
    ctx = StudyContext(
        name=name, config=config, out_dir=out, trials=trials, seed=seed, workers=workers, quick=quick,
        fingerprint=config_fingerprint(config, seed),
    )
    start = time.perf_counter()
    with trial_backend(backend, scheduler, workers):
        result: StudyResult = run(ctx)
    elapsed = time.perf_counter() - start
    payload = {"study": name, "trials": int(result.trials), "seed": seed, "elapsed_s": elapsed, "rows": result.rows}
    payload.update(result.extra)
    payload["config_hash"] = ctx.fingerprint
    try:
        (out / "results.json").write_text(json.dumps(payload, indent=2, default=_json_default))
    except OSError as exc:
        raise ConfigError(f"cannot write {out / 'results.json'}: {exc}") from exc
    return result
