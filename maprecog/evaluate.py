"""Every log against every map: the paper's tables, its ablation, and the figures' data.

A log's filters do not depend on the belief, so each log is run once (to its
end, on one thread) and every likelihood variant is replayed on the same
filter updates: the ablation compares the likelihoods on identical clouds, and
costs one run per log. Logs are independent and run in parallel processes.
Each variant's winner and steps equal what ``maprecog run --likelihood
<variant>`` prints for that log with the same seed.
"""

from __future__ import annotations

import dataclasses
import os
import statistics
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from maprecog.belief import NONE, BeliefTracker, none_log_likelihood
from maprecog.config import LIKELIHOODS, RunParams
from maprecog.errors import MaprecogError, ScanLogError
from maprecog.recognise import recognise
from maprecog.results import Recognition, ranking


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
    for entry in folder.iterdir():
        if entry.is_dir():
            if (entry / "metadata.yaml").is_file():
                yield str(entry)
            else:
                yield from _logs_under(entry, endings)
        elif entry.name.lower().endswith(endings) and not _inside_bag(entry):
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


def _init_worker(map_paths: list[str]) -> None:
    global _worker_maps
    from maprecog.io.mapserver import read_maps

    _worker_maps = read_maps(map_paths)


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
    cut-off last row) is the log's, and does not stop the evaluation.
    """
    from maprecog.io.registry import open_scans

    try:
        result = recognise(_worker_maps, open_scans(log, scan_format, reader_options), run_params)
    except MaprecogError as err:
        return str(err)
    except OSError as err:
        return f"{err.filename or log}: {err.strerror or err}"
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
    count = min(workers if workers > 0 else (os.cpu_count() or 1), len(jobs))
    outcomes: dict[str, tuple] = {}
    if count <= 1:
        _init_worker(list(map_paths))
        for job in jobs:
            outcomes[job[0]] = _checked(_run_log(*job))
            if on_log_done is not None:
                on_log_done(job[0])
    else:
        with ProcessPoolExecutor(
            count,
            mp_context=get_context("spawn"),
            initializer=_init_worker,
            initargs=(list(map_paths),),
        ) as pool:
            futures = {pool.submit(_run_log, *job): job[0] for job in jobs}
            for future in as_completed(futures):
                outcomes[futures[future]] = _checked(future.result())
                if on_log_done is not None:
                    on_log_done(futures[future])
    return Evaluation(
        maps=names,
        logs=list(logs),
        variants=list(variants),
        runs=[run for log in logs for run in outcomes[log][0]],
        params=params,
        results={log: outcomes[log][2] for log in logs} if keep_results else None,
        warnings={log: outcomes[log][1] for log in logs if outcomes[log][1]},
    )


def _checked(outcome: tuple | str) -> tuple:
    if isinstance(outcome, str):
        raise MaprecogError(outcome)
    return outcome
