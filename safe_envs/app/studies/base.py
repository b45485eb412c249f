"""Shared machinery of the thesis study reproductions.

A study is a function ``run(ctx: StudyContext) -> StudyResult``. This module gives it

* :class:`TrialStore` — per-trial records appended to ``DIR/trials.jsonl`` as they finish, so a
  killed run resumes without losing or repeating trials;
* :func:`run_trials` — runs the missing trials (in parallel through joblib with ``--workers``),
  with a tqdm progress bar, appending each record as it arrives;
* :func:`format_table` — a plain-text table shaped like the thesis's;
* :func:`reproduce` — loads ``configs/STUDY.yaml``, runs the study, prints its table and writes
  ``DIR/results.json`` = {"study", "trials", "seed", "elapsed_s", "rows"} (ARCHITECTURE.md).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from safe_envs.config import configs_dir, load_yaml, merge_config
from safe_envs.errors import ConfigError
from safe_envs.registry import Registry

#: study name → its ``run(ctx) -> StudyResult`` (``safe-envs reproduce NAME``)
STUDIES = Registry("study")
STUDIES.register("shoot-the-gap", "safe_envs.app.studies.shoot_the_gap:run", "§3.4.1, Figs 3.1–3.4: 7 controllers × 2 regressors + robustness sweep")
STUDIES.register("intersection", "safe_envs.app.studies.intersection:run", "Tables 2.1–2.2, Figs 2.3–2.4: 0-CBF, FF-CBF, RFF-CBF × straight, left turn")
STUDIES.register("stochastic-robot", "safe_envs.app.studies.stochastic_robot:run", "Tables 5.1–5.2, Figs 5.1–5.2: S-CBF and RA-CBF rows")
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

    def n_trials(self, default: int) -> int:
        """The trial count: --trials if given, else the config's (or its quick value)."""
        if self.trials is not None:
            return int(self.trials)
        return int(default)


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
    """Append-only JSON-lines store of per-trial records keyed by their identifying fields."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.records: dict[str, dict] = {}
        if self.path.exists():
            text = self.path.read_text()
            if text and not text.endswith("\n"):
                # a run killed mid-write left half a line: end it, so the next record starts on its own line
                with self.path.open("a") as fh:
                    fh.write("\n")
            for line in text.splitlines():
                line = line.strip()
                if not line:
                    continue
                try:
                    rec = json.loads(line)
                except json.JSONDecodeError:
                    continue  # a line cut short by a kill: that trial simply runs again
                self.records[_key(rec["key"])] = rec

    def has(self, key: dict) -> bool:
        return _key(key) in self.records

    def get(self, key: dict) -> dict:
        return self.records[_key(key)]

    def append(self, record: dict) -> None:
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


def run_trials(
    keys: Sequence[dict],
    trial_fn: Callable[[dict], dict],
    store: TrialStore,
    workers: int = 1,
    desc: str = "trials",
    unit: str = "trial",
) -> list[dict]:
    """Run ``trial_fn(key) -> result`` for every key not yet in ``store``; return all records in key order.

    ``trial_fn`` must be a module-level function (joblib pickles it for worker processes). Each
    record is ``{"key": key, **result}``.
    """
    from tqdm.auto import tqdm

    todo = [k for k in keys if not store.has(k)]
    if todo:
        bar = tqdm(total=len(keys), initial=len(keys) - len(todo), desc=desc, unit=unit)
        if workers > 1:
            from joblib import Parallel, delayed

            results = Parallel(n_jobs=workers, return_as="generator_unordered")(
                delayed(_keyed)(trial_fn, k) for k in todo
            )
        else:
            results = (_keyed(trial_fn, k) for k in todo)
        for record in results:
            store.append(record)
            bar.update(1)
        bar.close()
    return [store.get(k) for k in keys]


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
    cfg = load_yaml(path if path is not None else configs_dir() / f"{name}.yaml")
    if cfg.get("study", name) != name:
        raise ConfigError(f"config is for study {cfg.get('study')!r}, not {name!r}")
    return cfg


def reproduce(
    name: str,
    out_dir: str | Path | None = None,
    trials: int | None = None,
    seed: int | None = None,
    workers: int = 1,
    quick: bool = False,
    config_path: str | Path | None = None,
    overrides: dict | None = None,
) -> StudyResult:
    """Run study ``name`` and write ``out_dir/results.json``; returns the result."""
    run = STUDIES.load(name)
    config = load_study_config(name, config_path)
    if overrides:
        config = merge_config(config, overrides, where=f"{name} study config")
    if quick:
        config = merge_config(config, config.get("quick", {}), where=f"{name}.quick")
    seed = int(config.get("seed", 0) if seed is None else seed)
    out = Path(out_dir if out_dir is not None else Path("results") / name)
    out.mkdir(parents=True, exist_ok=True)
    ctx = StudyContext(name=name, config=config, out_dir=out, trials=trials, seed=seed, workers=max(1, int(workers)), quick=quick)
    start = time.perf_counter()
    result: StudyResult = run(ctx)
    elapsed = time.perf_counter() - start
    payload = {"study": name, "trials": int(result.trials), "seed": seed, "elapsed_s": elapsed, "rows": result.rows}
    payload.update(result.extra)
    (out / "results.json").write_text(json.dumps(payload, indent=2, default=_json_default))
    return result
