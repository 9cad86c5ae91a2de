"""The result document: one dict, one JSON writer, one text table.

The JSON schema (documented in the README) is built here only, so the text
output, ``--json``, ``--jsonl`` and the plots all read the same numbers.
"""

from __future__ import annotations

import dataclasses
import json
import math
import statistics
from typing import IO

from maprecog.results import Decision, Recognition, StepRecord

SCHEMA_VERSION = 2


def _clean(value):
    """JSON-safe copy: non-finite floats become null, tuples lists."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


def step_to_dict(record: StepRecord) -> dict:
    """One filter update: step, stamp, scan index, beliefs, and per map f, ||Sigma||, N."""
    return {
        "step": record.step,
        "stamp": record.stamp,
        "scan": record.scan_index,
        "blind": record.blind,
        "beams": record.beams,
        "beliefs": dict(record.beliefs),
        "none": record.none,
        "continuity": record.continuity,
        "maps": {
            name: {
                "f": m.f,
                "cov_norm": m.cov_norm,
                "particles": m.particles,
                "log_likelihood": m.log_likelihood,
                "log_evidence": m.log_evidence,
                "fit": m.fit,
                "bins": m.bins,
            }
            for name, m in record.maps.items()
        },
    }


def decision_to_dict(decision: Decision) -> dict:
    """One decision: the update and scan index where it was made, and what it says."""
    return {
        "step": decision.step,
        "scan": decision.scan_index,
        "verdict": decision.verdict,
        "map": decision.map,
    }


def result_to_dict(result: Recognition, include_history: bool = True) -> dict:
    """The whole run as one JSON-ready document."""
    belief = result.params.belief
    doc = {
        "schema": SCHEMA_VERSION,
        "winner": result.winner,
        "verdict": result.verdict,
        "decisions": [decision_to_dict(d) for d in result.decisions],
        "none": result.none_belief,
        "closest": None
        if result.closest is None
        else {"map": result.closest[0], "fit": result.closest[1]},
        "decided": result.decided,
        "steps": result.steps,
        "updates": result.updates,
        "scans": result.scans,
        "threshold": belief.threshold,
        "likelihood": belief.likelihood,
        "cov_norm": belief.cov_norm,
        "seed": result.params.seed,
        "interrupted": result.interrupted,
        "warnings": list(result.warnings),
        "ranking": [
            {"map": name, "rank": rank, "belief": b}
            for rank, (name, b) in enumerate(result.ranking, start=1)
        ],
        "pose": result.pose,
        "params": dataclasses.asdict(result.params.amcl),
        "belief": dataclasses.asdict(belief),
    }
    if include_history:
        doc["history"] = [step_to_dict(r) for r in result.history]
    return _clean(doc)


def dump_json(doc: dict, handle: IO[str], indent: int | None = 2) -> None:
    """Write a document deterministically (sorted keys), newline-terminated."""
    handle.write(json.dumps(_clean(doc), sort_keys=True, indent=indent, allow_nan=False))
    handle.write("\n")
    handle.flush()


def format_text(result: Recognition) -> str:
    """The ranking table, the steps taken and the winner's pose, for people."""
    lines = []
    width = max([len(n) for n in result.maps] + [3])
    lines.append(f"{'rank':>4}  {'map':<{width}}  belief")
    for rank, (name, b) in enumerate(result.ranking, start=1):
        lines.append(f"{rank:>4}  {name:<{width}}  {b:.4f}")
    if result.none_belief is not None:
        lines.append(f"{'':>4}  {'(none)':<{width}}  {result.none_belief:.4f}")
    if len(result.decisions) > 1:
        lines.append("")
        for d in result.decisions:
            said = d.map if d.map is not None else "none of the maps"
            lines.append(f"update {d.step} (scan {d.scan_index}): {said}")
    last = result.decisions[-1] if result.decisions else None
    if last is not None and last.map is None:
        verdict = f"decided: none of the maps, after {last.step} filter updates"
        if result.closest is not None:
            name, fit = result.closest
            verdict += f" (closest: {name}, fit {fit:.2f})"
    elif last is not None:
        verdict = f"decided on {last.map} after {last.step} filter updates"
    elif result.interrupted:
        plural = "" if result.updates == 1 else "s"
        verdict = f"undecided when stopped, after {result.updates} filter update{plural}"
    elif result.updates <= 1:
        verdict = "undecided: the robot never moved far enough for a second filter update"
    else:
        verdict = f"undecided after {result.updates} filter updates ({_why_undecided(result)})"
    lines.append("")
    lines.append(f"{verdict} ({result.scans} scans read)" if result.scans else verdict)
    if result.pose is not None:
        p = result.pose
        cov = p["covariance"]
        lines.append(
            f"pose on {result.winner}: x={p['x']:.3f} m  y={p['y']:.3f} m  "
            f"theta={math.degrees(p['theta']):.1f} deg  "
            f"(sd x {math.sqrt(max(cov[0][0], 0)):.3f} m, y {math.sqrt(max(cov[1][1], 0)):.3f} m, "
            f"yaw {math.degrees(math.sqrt(max(cov[2][2], 0))):.1f} deg)"
        )
    if result.interrupted:
        lines.append("interrupted: results so far")
    return "\n".join(lines)


def _mean_rank(runs, name: str) -> float:
    return sum(r.rank_of(name) for r in runs) / len(runs)


def evaluation_tables(evaluation, likelihood: str) -> tuple[dict, dict]:
    """Table I (env -> map -> mean rank over the env's logs) and Table II (env -> steps)."""
    runs = evaluation.runs_of(likelihood)
    table1, table2 = {}, {}
    for env in evaluation.environments():
        own = [r for r in runs if r.truth == env]
        table1[env] = {name: _mean_rank(own, name) for name in evaluation.maps}
        steps = sorted(r.steps for r in own if r.decided and r.winner == env)
        table2[env] = {
            "logs": len(own),
            "decided_right": len(steps),
            "decided_wrong": sum(1 for r in own if r.decided and r.winner != env),
            "median_steps": float(statistics.median(steps)) if steps else None,
        }
    return table1, table2


def evaluation_to_dict(evaluation) -> dict:
    """An evaluation as one JSON-ready document (schema in the README)."""
    summary = {}
    table1 = {}
    table2 = {}
    for lik in evaluation.variants:
        s = evaluation.summary(lik)
        summary[lik] = {
            "accuracy": s.accuracy,
            "correct": s.correct,
            "logs_with_truth": s.with_truth,
            "wrong_decisions": s.wrong_decisions,
            "none_decisions": s.none_decisions,
            "undecided": s.undecided,
            "median_steps": s.median_steps,
        }
        table1[lik], table2[lik] = evaluation_tables(evaluation, lik)
    belief = evaluation.params.belief
    doc = {
        "schema": SCHEMA_VERSION,
        "maps": list(evaluation.maps),
        "likelihoods": list(evaluation.variants),
        "threshold": belief.threshold,
        "cov_norm": belief.cov_norm,
        "seed": evaluation.params.seed,
        "params": dataclasses.asdict(evaluation.params.amcl),
        "runs": [
            {
                "log": r.log,
                "truth": r.truth,
                "likelihood": r.likelihood,
                "winner": r.winner,
                "verdict": r.verdict,
                "decided": r.decided,
                "steps": r.steps,
                "updates": r.updates,
                "ranking": [
                    {"map": name, "rank": rank, "belief": b}
                    for rank, (name, b) in enumerate(r.ranking, start=1)
                ],
            }
            for r in evaluation.runs
        ],
        "summary": summary,
        "warnings": {log: list(w) for log, w in evaluation.warnings.items()},
        "table1": table1,
        "table2": table2,
    }
    return _clean(doc)


def _grid(header: list[str], rows: list[list[str]]) -> list[str]:
    """Rows of a text table: first column left-aligned, the others right-aligned."""
    widths = [max(len(str(c)) for c in col) for col in zip(header, *rows, strict=True)]

    def line(cells: list[str]) -> str:
        return "  ".join(
            f"{c:<{w}}" if i == 0 else f"{c:>{w}}"
            for i, (c, w) in enumerate(zip(cells, widths, strict=True))
        ).rstrip()

    return [line(header)] + [line(r) for r in rows]


def _fmt_rank(value: float) -> str:
    return str(int(value)) if value == int(value) else f"{value:.1f}"


def format_evaluation(evaluation) -> str:
    """Tables I and II per likelihood, then the comparison of the likelihoods."""
    lines = []
    envs = evaluation.environments()
    for lik in evaluation.variants:
        table1, table2 = evaluation_tables(evaluation, lik)
        several = any(t["logs"] > 1 for t in table2.values())
        lines.append(
            f"Table I ({lik}): rank of each map (rows) on each environment's logs (columns)"
            + (", mean over its logs" if several else "")
        )
        rows = [[m] + [_fmt_rank(table1[e][m]) for e in envs] for m in evaluation.maps]
        lines += _grid(["map"] + envs, rows)
        lines.append("")
        lines.append(f"Table II ({lik}): filter updates to the threshold on the own map")
        cells = []
        for e in envs:
            t = table2[e]
            value = "-" if t["median_steps"] is None else _fmt_rank(t["median_steps"])
            if several:
                value += f" ({t['decided_right']}/{t['logs']})"
            cells.append(value)
        label = "steps (decided right/logs)" if several else "steps"
        lines += _grid([""] + envs, [[label] + cells])
        lines.append("")
    header = [
        "likelihood",
        "top-1 accuracy",
        "median steps",
        "wrong decisions",
        "none",
        "undecided",
    ]
    rows = []
    for lik in evaluation.variants:
        s = evaluation.summary(lik)
        acc = "-" if s.accuracy is None else f"{s.correct}/{s.with_truth} ({100 * s.accuracy:.0f}%)"
        med = "-" if s.median_steps is None else _fmt_rank(s.median_steps)
        rows.append(
            [lik, acc, med, str(s.wrong_decisions), str(s.none_decisions), str(s.undecided)]
        )
    lines += _grid(header, rows)
    unknown = len({r.log for r in evaluation.runs if r.truth is None})
    if unknown:
        lines.append(f"({unknown} logs with no known true map are not scored)")
    return "\n".join(lines)


def _why_undecided(result: Recognition) -> str:
    """Which part of the decision rule held the run back: the threshold, or the fit."""
    belief = result.params.belief
    leader, top = result.ranking[0] if result.beliefs else (None, 0.0)
    if top < belief.threshold or belief.decision_rule == "paper":
        return f"no belief reached {belief.threshold}"
    fit = result.closest[1] if result.closest is not None else None
    last = "" if fit is None else f"; its last fit {fit:.2f}"
    return (
        f"{leader}'s belief reached {belief.threshold}, but its fit was not >= min_fit "
        f"{belief.min_fit:.2f} at {belief.explained_updates} consecutive updates{last}"
    )
