"""Whether two checkouts give the intersection study the same trial records, bit for bit.

    python benchmarks/intersection_identity.py --against /work/main [--trials 10] [--profiles thesis,author,author-no-v4,author-nncomm]
        [--scenarios straight,left_turn] [--controllers cbf,e-cbf,ff-cbf,rff-cbf]

Stored study records (results/*/trials.jsonl) are reused by a resumed run, so a speed-up of the
filter must not change a single trial. For every profile (the thesis-text config, the author-code
config, the author config without the vehicle-4 target, and the author config with vehicle 4
non-communicating), both scenarios and the controllers ``cbf``, ``e-cbf``, ``ff-cbf``, ``rff-cbf``,
this runs ``--trials`` trials of the study's own ``simulate`` in a worker on each checkout (this one
and ``--against``, see ``code_trees.py``) and compares every record field with ``==`` and a sha256 of
the closed-loop series (states, applied controls, the filter's reported values, h0) byte for byte,
and says which step each tree's filter took (the fused step's native kernel, its CPython source, or
another path). Exit status 1 if any trial differs.
"""

from __future__ import annotations

import argparse
import hashlib
import sys
import time
from pathlib import Path

from code_trees import TreeWorker

ROOT = Path(__file__).resolve().parent.parent
#: profile → (config file, overrides of its keys)
PROFILES = {
    "thesis": ("configs/intersection.yaml", {}),
    "author": ("configs/intersection-author.yaml", {}),
    "author-no-v4": ("configs/intersection-author-no-v4.yaml", {}),
    "author-nncomm": ("configs/intersection-author.yaml", {"non_communicating_vehicles": [3]}),
}
CONTROLLERS = ("cbf", "e-cbf", "ff-cbf", "rff-cbf")
SCENARIOS = ("straight", "left_turn")


def fused_step_kind(config: str, overrides: dict, scenario: str, controller: str) -> str:
    """Which filter step the study row's filter takes on this tree — ``native`` (the fused step's numba
    kernel, taken from the first call: a study takes it after its first calls), ``CPython`` (the fused
    step's generated source), or ``other`` (no fused step) — called before the row's trials."""
    from intersection import native_from_the_start, study_options

    from safe_envs.app.studies.intersection import _setup
    from wrappers.filter import find_filter

    options = study_options(config, overrides)
    env = _setup(scenario, controller, options["env_overrides"], options["filter_options"], options["agent"], options["roles"])[0]
    step = native_from_the_start(find_filter(env)).float_step
    fused = getattr(step, "fused", None)
    if fused is None:
        return "other"
    return "native" if getattr(fused, "native", "no kernel in this tree") is None else "CPython"


def trial_records(config: str, overrides: dict, scenario: str, controller: str, trials: int) -> list[tuple[dict, str]]:
    """(record, series digest) of trials 0 … trials − 1 of one study row, run by the study's ``simulate``
    with the options its ``run`` builds from the config (runs in a worker: imports that tree's code)."""
    from intersection import study_options

    from safe_envs.app.studies.intersection import simulate, trial_seed
    from safe_envs.config import load_yaml

    cfg = {**load_yaml(config), **overrides}
    options = study_options(config, overrides)
    out = []
    for k in range(trials):
        key = {"scenario": scenario, "cbf": controller, "trial": k, "seed": trial_seed(int(cfg.get("seed", 0)), k)}
        record = simulate(key, record=True, **options)
        series = record.pop("series")
        record.pop("pairs")
        digest = hashlib.sha256()
        for name in ("t", "states", "u", "H", "h0"):
            digest.update(series[name].tobytes())
        out.append((record, digest.hexdigest()))
    return out


def package_paths() -> tuple[str, str]:
    """Where the worker's ``safe_envs`` and ``wrappers`` come from (to show which trees are compared)."""
    import safe_envs
    import wrappers

    return safe_envs.__file__, wrappers.__file__


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--against", required=True, help="the other checkout (e.g. /work/main)")
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--profiles", default=",".join(PROFILES))
    ap.add_argument("--controllers", default=",".join(CONTROLLERS))
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    args = ap.parse_args()
    ours, theirs = TreeWorker(ROOT), TreeWorker(args.against)
    start = time.perf_counter()
    differing = 0
    for worker in (ours, theirs):
        print("code:", *worker.call("intersection_identity:package_paths"))
    print(f"{'profile':14s} {'scenario':10s} {'controller':10s} trials  records equal  series equal  steps (this / other)")
    try:
        for profile in args.profiles.split(","):
            config, overrides = PROFILES[profile]
            for scenario in args.scenarios.split(","):
                for controller in args.controllers.split(","):
                    call = ("intersection_identity:trial_records", str(ROOT / config), overrides, scenario, controller, args.trials)
                    kinds = [worker.call("intersection_identity:fused_step_kind", *call[1:5]) for worker in (ours, theirs)]
                    ours.submit(*call)
                    theirs.submit(*call)
                    a, b = ours.result(), theirs.result()
                    records = sum(ra == rb for (ra, _), (rb, _) in zip(a, b))
                    series = sum(da == db for (_, da), (_, db) in zip(a, b))
                    differing += (len(a) - records) + (len(a) - series)
                    print(f"{profile:14s} {scenario:10s} {controller:10s} {len(a):6d}  {records:13d}  {series:12d}  {' / '.join(kinds)}", flush=True)
    finally:
        ours.close()
        theirs.close()
    print(f"wall {time.perf_counter() - start:.0f} s; {'ALL IDENTICAL' if differing == 0 else f'{differing} DIFFERENCES'}")
    return 0 if differing == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
