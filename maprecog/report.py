"""The result document: one dict, one JSON writer, one text table.

The JSON schema (documented in the README) is built here only, so the text
output, ``--json``, ``--jsonl`` and the plots all read the same numbers.
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import IO

from maprecog.recognise import Recognition, StepRecord

SCHEMA_VERSION = 1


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
        "beliefs": dict(record.beliefs),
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


def result_to_dict(result: Recognition, include_history: bool = True) -> dict:
    """The whole run as one JSON-ready document."""
    belief = result.params.belief
    doc = {
        "schema": SCHEMA_VERSION,
        "winner": result.winner,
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
    if result.decided:
        verdict = f"decided on {result.winner} after {result.steps} filter updates"
    elif result.updates == 0:
        verdict = "undecided: the robot never moved enough for a filter update"
    else:
        verdict = (
            f"undecided after {result.updates} filter updates "
            f"(no belief reached {result.params.belief.threshold})"
        )
    lines.append("")
    lines.append(f"{verdict} ({result.scans} scans read)")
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
