"""Every log against every map: the paper's tables, its ablation, and the figures' data.

A log's filters do not depend on the belief, so each log is run once (to its
end, on one thread) and every likelihood variant is replayed on the same
filter updates: the ablation compares the likelihoods on identical clouds, and
costs one run per log. Logs are independent and run in parallel processes.
Each variant's winner and steps equal what ``maprecog run --likelihood
<variant>`` prints for that log with the same seed.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import queue
import signal
import statistics
import warnings
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from multiprocessing import active_children, get_context
from pathlib import Path

import numpy as np

from maprecog.belief import NONE, BeliefTracker, none_log_likelihood
from maprecog.config import LIKELIHOODS, RunParams
from maprecog.errors import ConfigError, MaprecogError, ScanLogError
from maprecog.recognise import recognise
from maprecog.results import Recognition, ranking

# Most worker processes: each holds every map and its filters' buffers.
MAX_WORKERS = 256
# How often evaluate checks that no worker process has died while none finished (s).
WORKER_POLL_SECONDS = 0.5


@dataclass(frozen=True)
class VariantRun:
    """One log under one likelihood: what ``run`` would report, plus the belief trace."""

    log: str
    truth: str | None
    likelihood: str
    winner: str | None
    decided: bool
    steps: int | None
    updates: int
    ranking: list[tuple[str, float]]
    beliefs: np.ndarray  # (updates, maps): the belief after each filter update
    verdict: str = "undecided"  # "map", "none" or "undecided", as the run's

    @property
    def correct(self) -> bool | None:
        """Whether the true map ranks first among the maps (None: no known true map)."""
        if self.truth is None:
            return None
        return bool(self.ranking) and self.ranking[0][0] == self.truth

    def rank_of(self, name: str) -> int:
        return [m for m, _ in self.ranking].index(name) + 1


@dataclass(frozen=True)
class VariantSummary:
    """Top-1 accuracy, wrong decisions and steps of one likelihood over all logs."""

    likelihood: str
    correct: int
    with_truth: int
    wrong_decisions: int  # decided on a map that is not the log's
    undecided: int
    median_steps: float | None
    none_decisions: int = 0  # decided that the robot is on none of the maps

    @property
    def accuracy(self) -> float | None:
        return self.correct / self.with_truth if self.with_truth else None


@dataclass
class Evaluation:
    """All runs of an evaluation, in log order then variant order."""

    maps: list[str]
    logs: list[str]
    variants: list[str]
    runs: list[VariantRun]
    params: RunParams
    results: dict[str, Recognition] | None = None  # per log, when asked for (keep_results)
    warnings: dict[str, list[str]] = dataclasses.field(default_factory=dict)  # per log, if any

    def runs_of(self, likelihood: str) -> list[VariantRun]:
        return [r for r in self.runs if r.likelihood == likelihood]

    def summary(self, likelihood: str) -> VariantSummary:
        runs = self.runs_of(likelihood)
        judged = [r for r in runs if r.truth is not None]
        steps = [r.steps for r in runs if r.decided]
        return VariantSummary(
            likelihood=likelihood,
            correct=sum(1 for r in judged if r.correct),
            with_truth=len(judged),
            wrong_decisions=sum(1 for r in judged if r.verdict == "map" and r.winner != r.truth),
            undecided=sum(1 for r in runs if not r.decided),
            median_steps=float(statistics.median(steps)) if steps else None,
            none_decisions=sum(1 for r in runs if r.verdict == "none"),
        )

    def environments(self) -> list[str]:
        """True maps that have logs, in map order (the columns of Tables I and II)."""
        truths = {r.truth for r in self.runs if r.truth is not None}
        return [m for m in self.maps if m in truths]


def find_logs(paths: Iterable[str | os.PathLike[str]], extensions: Sequence[str]) -> list[str]:
    """Scan logs named by ``paths``: files as given, folders searched recursively (sorted).

    In a folder, a file counts when its name ends with one of ``extensions``,
    and a subfolder holding ``metadata.yaml`` is one log (a ROS 2 bag).
    """
    logs: list[str] = []
    for path in paths:
        path = Path(path)
        if path.is_dir() and not (path / "metadata.yaml").is_file():
            found = sorted(_logs_under(path, tuple(e.lower() for e in extensions)))
            if not found:
                raise ScanLogError(
                    f"no scan logs ({', '.join(extensions)}) in this folder", path=path
                )
            logs.extend(found)
        elif path.exists():
            logs.append(str(path))
        else:
            raise ScanLogError("no such file or folder", path=path)
    return logs


def _logs_under(folder: Path, endings: tuple[str, ...]) -> Iterator[str]:
    """Regular files and bag folders under ``folder``; a FIFO or a device is no log here."""
    for entry in folder.iterdir():
        if entry.is_dir():
            if (entry / "metadata.yaml").is_file():
                yield str(entry)
            else:
                yield from _logs_under(entry, endings)
        elif entry.is_file() and entry.name.lower().endswith(endings) and not _inside_bag(entry):
            yield str(entry)


def _inside_bag(path: Path) -> bool:
    return (path.parent / "metadata.yaml").is_file()


def infer_truth(log: str, maps: Sequence[str], overrides: dict[str, str]) -> str | None:
    """The log's true map: an override, else its parent folder's name, else its stem."""
    key = os.path.normpath(os.path.abspath(log))
    if key in overrides:
        return overrides[key]
    path = Path(log)
    for candidate in (path.parent.name, path.stem):
        if candidate in maps:
            return candidate
    return None


def normalise_overrides(pairs: dict[str, str], logs: Sequence[str], maps: Sequence[str]):
    """``--truth LOG=MAP`` keyed by absolute log path; every LOG and MAP must exist."""
    known = {os.path.normpath(os.path.abspath(log)) for log in logs}
    out = {}
    for log, name in pairs.items():
        key = os.path.normpath(os.path.abspath(log))
        if key not in known:
            raise MaprecogError(f"--truth names a log that is not evaluated: {log}")
        if name not in maps:
            raise MaprecogError(
                f"--truth {log}={name}: no map named {name!r} (maps: {', '.join(maps)})"
            )
        out[key] = name
    return out


def replay(result: Recognition, likelihood: str, params: RunParams) -> VariantRun:
    """The decision and the belief trace of one likelihood on a finished run's history."""
    names = result.maps
    tracker = BeliefTracker.for_params(len(names), params.belief, likelihood)
    trace = np.empty((len(result.history), len(names)))
    for k, record in enumerate(result.history):
        steps = [record.maps[n] for n in names]
        none_log = none_log_likelihood(params.belief, record.continuity, record.beams)
        trace[k] = tracker.observe(steps, record.blind, likelihood, none_log)
    final = ranking(dict(zip(names, map(float, tracker.probabilities), strict=True)))
    winner = final[0][0] if result.history else None
    verdict = "undecided"
    if tracker.decided is not None:
        verdict = "none" if tracker.decided == NONE else "map"
        winner = None if tracker.decided == NONE else names[tracker.decided]
    elif (tracker.none_probability or 0.0) > final[0][1]:
        winner = None
    return VariantRun(
        log="",
        truth=None,
        likelihood=likelihood,
        winner=winner,
        verdict=verdict,
        decided=tracker.decided_at is not None,
        steps=tracker.decided_at,
        updates=len(result.history),
        ranking=final,
        beliefs=trace,
    )


_worker_maps = None
_worker_announced = None


def _init_worker(map_paths: list[str], announced=None) -> None:
    """Read the maps once per process; ``announced`` is the queue a worker announces each
    log on as it starts it, so that the log of a worker that dies can be named."""
    global _worker_maps, _worker_announced
    from maprecog.io.mapserver import read_maps

    _worker_maps = read_maps(map_paths)
    _worker_announced = announced


def _run_log(
    log: str,
    truth: str | None,
    variants: list[str],
    run_params: RunParams,
    replay_params: RunParams,
    scan_format: str | None,
    reader_options,
    keep_result: bool = False,
):
    """One log, all variants: (runs, the run's warnings, the run if kept).

    Errors come back as text (exceptions lose their fields on the way from a
    worker process). A warning (a blind scan, a robot that never moved, a
    cut-off last row, a Python warning a reader raised) is the log's, and does
    not stop the evaluation.
    """
    from maprecog.io.registry import open_scans

    if _worker_announced is not None:
        _worker_announced.put((os.getpid(), log))
    try:
        with warnings.catch_warnings(record=True) as caught:
            result = recognise(
                _worker_maps, open_scans(log, scan_format, reader_options), run_params
            )
    except MaprecogError as err:
        return str(err)
    except OSError as err:
        return f"{err.filename or log}: {err.strerror or err}"
    result.warnings.extend(" ".join(str(w.message).split()) for w in caught)
    runs = [
        dataclasses.replace(replay(result, v, replay_params), log=log, truth=truth)
        for v in variants
    ]
    return runs, result.warnings, (result if keep_result else None)


def evaluate(
    map_paths: Sequence[str],
    logs: Sequence[str],
    params: RunParams,
    variants: Sequence[str] = ("evidence",),
    truth: dict[str, str] | None = None,
    workers: int = 1,
    scan_format: str | None = None,
    reader_options=None,
    on_log_done: Callable[[str], None] | None = None,
    keep_results: bool = False,
) -> Evaluation:
    """Run every log against all maps, here (``workers`` 1) or in ``workers`` processes
    (0: one per core).

    A bad log stops the evaluation with its one-line error (MaprecogError); a
    log's warnings are kept in ``Evaluation.warnings`` and the evaluation goes on.
    ``keep_results`` keeps each log's full run (every update of every map), for
    replaying it under another decision rule with :func:`replay`.
    """
    from maprecog.io.mapserver import read_maps

    for v in variants:
        if v not in LIKELIHOODS:
            raise MaprecogError(f"unknown likelihood {v!r}; known: {', '.join(LIKELIHOODS)}")
    names = [g.name for g in read_maps(map_paths)]
    overrides = normalise_overrides(truth or {}, logs, names)
    # The filters run to the end of each log on one thread (processes give the
    # parallelism); the replay then applies the caller's stop rule per variant.
    run_params = dataclasses.replace(
        params, threads=1, belief=dataclasses.replace(params.belief, stop=False)
    )
    jobs = [
        (
            log,
            infer_truth(log, names, overrides),
            list(variants),
            run_params,
            params,
            scan_format,
            reader_options,
            keep_results,
        )
        for log in logs
    ]
    if not (isinstance(workers, int) and 0 <= workers <= MAX_WORKERS):
        raise ConfigError(f"workers must be an integer in [0, {MAX_WORKERS}], not {workers!r}")
    count = min(workers if workers > 0 else (os.cpu_count() or 1), len(jobs))
    outcomes: dict[str, tuple] = {}
    if count <= 1:
        _init_worker(list(map_paths))
        for job in jobs:
            outcomes[job[0]] = _checked(_run_log(*job))
            if on_log_done is not None:
                on_log_done(job[0])
    else:
        outcomes = _run_in_processes(jobs, list(map_paths), count, on_log_done)
    return Evaluation(
        maps=names,
        logs=list(logs),
        variants=list(variants),
        runs=[run for log in logs for run in outcomes[log][0]],
        params=params,
        results={log: outcomes[log][2] for log in logs} if keep_results else None,
        warnings={log: outcomes[log][1] for log in logs if outcomes[log][1]},
    )


def _run_in_processes(
    jobs: list[tuple], map_paths: list[str], count: int, on_log_done
) -> dict[str, tuple]:
    """Every job on ``count`` worker processes: the outcome of each log, by log.

    A worker that dies (killed, out of memory) breaks the pool: the evaluation
    ends with a MaprecogError naming the log it was evaluating. On any error or
    interrupt the workers are stopped at once, not waited for.
    """
    context = get_context("spawn")
    announced = context.Queue()
    others = set(active_children())
    pool = ProcessPoolExecutor(
        count, mp_context=context, initializer=_init_worker, initargs=(map_paths, announced)
    )
    started: list[tuple[int, str]] = []
    outcomes: dict[str, tuple] = {}
    try:
        futures = {pool.submit(_run_log, *job): job[0] for job in jobs}
        workers = set(active_children()) - others
        log = jobs[0][0]
        try:
            for future in _as_completed(futures, workers):
                log = futures[future]
                outcomes[log] = _checked(future.result())
                _drain(announced, started)
                if on_log_done is not None:
                    on_log_done(log)
        except BrokenProcessPool:
            for worker in workers:
                worker.terminate()  # a no-op for the ones that have ended
            pool.shutdown(wait=True)  # every worker has ended: their exit codes are known
            _drain(announced, started)
            unfinished = [name for _, name in started if name not in outcomes] or [log]
            dead = _logs_of_dead_workers(workers, started, outcomes)
            raise _died(dead, unfinished) from None
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        for worker in set(active_children()) - others:
            worker.terminate()
        raise
    finally:
        pool.shutdown(wait=True)
        announced.close()
        announced.join_thread()
    return outcomes


def _as_completed(futures, workers) -> Iterator:
    """The futures as they complete; BrokenProcessPool as soon as a worker has died.

    The pool notices a dead worker only when its manager thread wakes up, and on
    CPython 3.11 a worker spawned after the thread began waiting is not among what
    it waits on: with every other worker blocked (a log on a FIFO nobody writes)
    it would never wake. So the workers' exit codes are polled here too.
    """
    pending = set(futures)
    while pending:
        done, pending = wait(pending, timeout=WORKER_POLL_SECONDS, return_when=FIRST_COMPLETED)
        yield from done
        if not done and any(worker.exitcode not in (None, 0) for worker in workers):
            raise BrokenProcessPool("a worker process ended abruptly")


def _drain(announced, started: list[tuple[int, str]]) -> None:
    """Append to ``started`` the (worker pid, log) pairs announced since the last call."""
    with contextlib.suppress(queue.Empty, OSError, ValueError):
        while True:
            started.append(announced.get_nowait())


def _logs_of_dead_workers(workers, started: list[tuple[int, str]], finished) -> list[str]:
    """The logs that the workers which died (not stopped by the pool) were evaluating.

    When the pool breaks it stops the other workers with SIGTERM; a worker that
    ended otherwise (SIGKILL, a crash) is the one that broke it. Empty when that
    cannot be told, or the worker that died was between logs.
    """
    current = {pid: log for pid, log in started}  # each worker's last log
    stopped = (0, -signal.SIGTERM, None)
    return [
        current[w.pid]
        for w in workers
        if w.exitcode not in stopped and current.get(w.pid, "") not in ("", *finished)
    ]


def _died(logs: list[str], unfinished: list[str]) -> MaprecogError:
    """The error of a broken pool: a worker died while evaluating ``logs`` (if known), or
    while ``unfinished`` were evaluated."""
    why = "(killed, or out of memory?)"
    if logs:
        return MaprecogError(
            f"the worker process evaluating this log ended abruptly {why}; evaluate it alone "
            "with --workers 1 to see why",
            path=logs[0],
        )
    others = f" and {', '.join(unfinished[1:])} were" if len(unfinished) > 1 else " was"
    return MaprecogError(
        f"a worker process ended abruptly {why} while this log{others} being evaluated; "
        "evaluate with --workers 1 to see why",
        path=unfinished[0],
    )


def _checked(outcome: tuple | str) -> tuple:
    if isinstance(outcome, str):
        raise MaprecogError(outcome)
    return outcome
