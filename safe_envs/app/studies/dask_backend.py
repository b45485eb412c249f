"""Study trials as tasks on an existing Dask cluster (``safe-envs reproduce STUDY --backend dask --scheduler ADDRESS``).

The runner (:func:`safe_envs.app.studies.base.run_trials`) hands this backend the trials its
store does not hold yet; each becomes one task (``client.submit`` of the same module-level trial
function the loky backend pickles), and each record is yielded as soon as its task finishes, so
the runner appends it to ``trials.jsonl`` at once — a killed or disconnected run resumes exactly as
a loky run does. Records do not depend on the backend: every trial draws from its own seed in its
key (``trial_seed``), never from where or in which order it ran.

The scheduler (it unpickles the tasks) and every worker must import the same safe-envs
(``pip install -e ".[dask]"`` on each machine, or the same ``PYTHONPATH``); if one cannot, the run
stops with a :class:`ConfigError` saying so. Any other exception of a trial is raised here, as with loky.

Requires the optional ``dask`` extra (``dask[distributed]``).
"""

from __future__ import annotations

from typing import Callable, Iterator, Sequence

from safe_envs.errors import ConfigError

#: seconds to wait for the scheduler before giving up with a ConfigError
CONNECT_TIMEOUT_S = 10.0


def _distributed():
    try:
        import distributed
    except ImportError as exc:
        raise ConfigError(
            "--backend dask needs the 'dask' extra: pip install -e '.[dask]' (dask[distributed])"
        ) from exc
    return distributed


def _missing_module(exc: BaseException) -> str | None:
    """The module a scheduler or worker failed to import, if that is what ``exc`` (or its cause) says."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if isinstance(exc, ModuleNotFoundError):
            return exc.name
        exc = exc.__cause__ or exc.__context__
    return None


class DaskBackend:
    """A client of the Dask scheduler at ``address`` (e.g. ``tcp://10.0.0.5:8786``) that runs trials."""

    name = "dask"

    def __init__(self, address: str) -> None:
        if not address:
            raise ConfigError(
                "--backend dask needs --scheduler ADDRESS, the address a running `dask scheduler` prints "
                "(e.g. tcp://10.0.0.5:8786)"
            )
        distributed = _distributed()
        self.address = str(address)
        try:
            self.client = distributed.Client(self.address, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            raise ConfigError(f"cannot connect to the Dask scheduler at {self.address!r}: {exc}") from exc

    def map_unordered(self, fn: Callable[[dict], dict], keys: Sequence[dict]) -> Iterator[dict]:
        """``fn(key)`` for every key as one task each; results in the order they finish.

        Leaving early (an error, Ctrl-C, the caller stopping) cancels the tasks not yet finished.
        """
        distributed = _distributed()
        futures = [self.client.submit(fn, key, pure=False) for key in keys]
        pending = set(futures)
        try:
            for future in distributed.as_completed(futures, loop=self.client.loop):
                try:
                    result = future.result()  # a trial's exception is raised here, as with loky
                except Exception as exc:
                    missing = _missing_module(exc)
                    if missing is None:
                        raise
                    raise ConfigError(
                        f"the Dask cluster at {self.address} cannot import {missing!r}: install the same safe-envs "
                        "on the scheduler and on every worker (pip install -e '.[dask]', or start them with the same "
                        f"PYTHONPATH) — {type(exc).__name__}: {exc}"
                    ) from exc
                pending.discard(future)
                future.release()  # the record lives on in the store; free the worker's copy
                yield result
        finally:
            if pending:
                self.client.cancel(list(pending))

    def close(self) -> None:
        self.client.close()
