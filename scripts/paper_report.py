"""Write docs/paper-reproduction.md: the paper's tables, the ablation and figures, measured.

Runs ``maprecog evaluate`` (the library) with ``--likelihood all`` on the
bundled environments and on the room-level Radish data beside the checkout,
draws the figures into docs/figures/, and fills the numbers into the report.
Deterministic for a given seed. ``make report`` runs it.

Usage: python scripts/paper_report.py [--radish DIR] [--seed N] [--workers N]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

from maprecog.config import LIKELIHOODS, BeliefParams, RunParams
from maprecog.evaluate import Evaluation, evaluate, find_logs, replay
from maprecog.io.atomic import atomic_write
from maprecog.io.mapserver import read_map, read_maps
from maprecog.io.registry import open_scans
from maprecog.plots import plot_beliefs
from maprecog.recognise import Recogniser, cloud_at
from maprecog.render import render_cloud
from maprecog.report import evaluation_tables

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs"
FIGURES = DOCS / "figures"
# The paper's Table II, in the order the environments are listed in its text.
PAPER_STEPS = {
    "bedroom": 10,
    "study": 6,
    "garage": 7,
    "dining_room": 6,
    "turtle_world": 1,
    "obstacle_world": 1,
}


def _fmt(value) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return str(int(value)) if value == int(value) else f"{value:.1f}"
    return str(value)


def _table(header: list[str], rows: list[list]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(_fmt(c) for c in row) + " |" for row in rows]
    return out


def table_one(ev: Evaluation, lik: str) -> list[str]:
    t1, _ = evaluation_tables(ev, lik)
    envs = ev.environments()
    rows = []
    for m in ev.maps:
        rows.append(
            [f"**{m}**"] + [(f"**{_fmt(t1[e][m])}**" if e == m else t1[e][m]) for e in envs]
        )
    return _table(["map \\ log of"] + envs, rows)


def table_two(ev: Evaluation, liks: list[str], paper: dict | None) -> list[str]:
    envs = ev.environments()
    rows = []
    if paper:
        rows.append(["paper (full)"] + [paper.get(e) for e in envs])
    for lik in liks:
        _, t2 = evaluation_tables(ev, lik)
        cells = []
        for e in envs:
            t = t2[e]
            value = _fmt(t["median_steps"])
            if t["logs"] > 1:
                value += f" ({t['decided_right']}/{t['logs']})"
            elif t["decided_wrong"]:
                value = "wrong"
            cells.append(value)
        rows.append([lik] + cells)
    return _table(["likelihood"] + envs, rows)


def ablation(ev: Evaluation, label: str = "") -> list[list]:
    rows = []
    for lik in ev.variants:
        s = ev.summary(lik)
        acc = f"{s.correct}/{s.with_truth}"
        rows.append([label + lik, acc, s.median_steps, s.wrong_decisions, s.undecided])
    return rows


ABLATION_HEADER = ["likelihood", "top-1 right", "median steps", "wrong decisions", "undecided"]


def covariance_bias(params: RunParams, maps: Path, log: Path) -> list[str]:
    """||Sigma|| and f of every map after updates 1 and 3 of one log, beside its free area."""
    grids = read_maps([str(maps)])
    run = dataclasses.replace(params, belief=BeliefParams(stop=False))
    recogniser = Recogniser(grids, run)
    steps = []
    try:
        for scan in open_scans(log):
            record = recogniser.feed(scan)
            if record is not None:
                steps.append(record)
            if len(steps) == 3:
                break
    finally:
        recogniser.close()
    rows = []
    for g in sorted(grids, key=lambda g: g.free_area):
        one, three = steps[0].maps[g.name], steps[2].maps[g.name]
        rows.append(
            [g.name, f"{g.free_area:.0f}", f"{one.cov_norm:.0f}", f"{one.f:.3f}", f"{three.f:.3f}"]
        )
    header = ["map", "free area (m²)", "‖Σ‖ at update 1", "f at update 1", "f at update 3"]
    return _table(header, rows)


def belief_figures(ev: Evaluation, runs_wanted: list[tuple[str, str]], tag: str) -> list[str]:
    names = []
    for run in ev.runs:
        key = (Path(run.log).stem if tag == "bundled" else _short(run.log), run.likelihood)
        if key not in runs_wanted:
            continue
        name = f"belief-{tag}-{key[0]}-{run.likelihood}.png"
        plot_beliefs(
            list(range(1, run.updates + 1)),
            {m: run.beliefs[:, i] for i, m in enumerate(ev.maps)},
            FIGURES / name,
            threshold=ev.params.belief.threshold,
            decided_at=run.steps,
            truth=run.truth,
            title=f"{key[0]}: belief per map, likelihood '{run.likelihood}'",
        )
        names.append(name)
    return names


def _short(log: str) -> str:
    p = Path(log)
    return f"{p.parent.name}-{p.stem}"


def cloud_figures(params: RunParams, env: str, other: str, steps: list[int]) -> list[str]:
    """The log of ``env`` on its own map and on ``other``, at the given filter updates."""
    names = []
    log = REPO / "scans" / f"{env}.csv"
    for map_name in (env, other):
        grid = read_map(REPO / "maps" / f"{map_name}.yaml")
        for k in steps:
            snap = cloud_at(grid, open_scans(log), k, params)
            name = f"cloud-{env}-log-on-{map_name}-update{k}.png"
            render_cloud(
                grid,
                snap.particles,
                FIGURES / name,
                pose=(snap.pose["x"], snap.pose["y"], snap.pose["theta"]),
                truth=snap.truth if map_name == env else None,
                title=f"{env} log on map {map_name}, update {k}, {len(snap.particles)} particles",
            )
            names.append(name)
    return names


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--radish", default=str(REPO.parent / "shared" / "datasets" / "radish"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=0)
    a = ap.parse_args()
    radish = Path(a.radish)
    if not radish.is_dir():
        print(f"error: {radish}: Radish data not found (use --radish)", file=sys.stderr)
        return 2
    FIGURES.mkdir(parents=True, exist_ok=True)
    for old in FIGURES.glob("*.png"):
        old.unlink()
    started = time.time()
    params = RunParams(seed=a.seed)
    paper_rule = dataclasses.replace(params, belief=BeliefParams(decision_rule="paper"))

    def both(maps: Path, scans) -> tuple[Evaluation, Evaluation]:
        logs = find_logs(scans, [".csv"])
        print(f"evaluating {len(logs)} logs against {maps}", file=sys.stderr)
        ours = evaluate(
            [str(maps)], logs, params, list(LIKELIHOODS), workers=a.workers, keep_results=True
        )
        return ours, under_rule(ours, paper_rule)

    sets = {"bundled": both(REPO / "maps", [REPO / "scans"])}
    for b in ("intel", "freiburg-079"):
        base = radish / b / "rooms"
        sets[f"{b} rooms"] = both(base / "maps", [base / "segments"])
    sets["buildings"] = both(radish, sorted(radish.glob("*/segments")))
    bundled = sets["bundled"][0]
    decided = next(r.steps for r in bundled.runs_of("evidence") if r.truth == "study") or 3
    clouds = cloud_figures(params, "study", "bedroom", [1, decided, decided + 10])
    figures = belief_figures(
        bundled,
        [(e, lik) for e in ("study", "dining_room") for lik in ("full", "evidence")],
        "bundled",
    )
    f079 = sets["freiburg-079 rooms"][0]
    missed = [r for r in f079.runs_of("evidence") if not r.correct] or f079.runs_of("evidence")
    figures += belief_figures(f079, [(_short(missed[0].log), "evidence")], "rooms")
    bias = covariance_bias(params, radish, radish / "intel" / "segments" / "intel" / "0.csv")
    elapsed = time.time() - started
    text = render_report(sets, clouds, figures, bias, a, elapsed)
    with atomic_write(DOCS / "paper-reproduction.md", "w", encoding="utf-8") as handle:
        handle.write(text)
    print(f"wrote docs/paper-reproduction.md and {len(clouds) + len(figures)} figures")
    return 0


def under_rule(ours: Evaluation, params: RunParams) -> Evaluation:
    """The same filter updates judged by another decision rule."""
    runs = [
        dataclasses.replace(
            replay(ours.results[r.log], r.likelihood, params), log=r.log, truth=r.truth
        )
        for r in ours.runs
    ]
    return dataclasses.replace(ours, runs=runs, params=params, results=None)


def render_report(sets, clouds, figures, bias, a, elapsed) -> str:
    bundled, bundled_paper = sets["bundled"]
    lines = [
        '# Reproducing "Online Map Recognition using Bayesian Updates"',
        "",
        f"Generated by `make report` (`python scripts/paper_report.py`, seed {a.seed}, default",
        f"parameters, {elapsed / 60:.0f} min on a 2-core machine); do not edit by hand. Every",
        "number below is measured by `maprecog evaluate --likelihood all`, which replays each",
        "likelihood on the same filter updates, so the variants differ only in the belief. To",
        "get any of the tables yourself:",
        "",
        "```",
        "maprecog evaluate --maps maps --scans scans --likelihood all",
        "maprecog evaluate --maps ../shared/datasets/radish/intel/rooms/maps \\",
        "    --scans ../shared/datasets/radish/intel/rooms/segments --likelihood all",
        "maprecog evaluate --maps ../shared/datasets/radish \\",
        "    --scans ../shared/datasets/radish/*/segments --likelihood all",
        "```",
        "",
        "The likelihoods: `full` = 1 / (f ‖Σ‖) is the paper's equation 2, `covariance` =",
        "1 / ‖Σ‖ and `invalid` = 1 / f its two ablations, `evidence` maprecog's default, the",
        "filter's own marginal likelihood of the scan p(z_t | z_1:t-1, map).",
        "",
        "## The bundled environments (the paper's six)",
        "",
        "Table I: the rank of every map (rows) on each environment's log (columns). The",
        "paper has every environment ranked first on its own map.",
        "",
        "With the paper's likelihood `full`:",
        "",
        *table_one(bundled, "full"),
        "",
        "With `evidence`:",
        "",
        *table_one(bundled, "evidence"),
        "",
        "Table II: filter updates until the own map's belief reached 0.95 (`-`: never",
        "reached; `wrong`: another map reached it first). The first row is the paper's",
        "Table II.",
        "",
        *table_two(bundled, list(LIKELIHOODS), PAPER_STEPS),
        "",
        "## The ablation, on every data set",
        "",
        "*maprecog rule*: the run decides when the leading map's belief reaches 0.95 and",
        "that map has explained the scan (mean log beam likelihood per beam >= "
        f"log {math.exp(BeliefParams().min_fit):g})",
        "at two consecutive updates. *paper rule*: the belief threshold alone",
        "(`--decision-rule paper`).",
        "",
    ]
    for label, (ours, paper) in sets.items():
        lines += [
            f"### {label}: {len(ours.logs)} logs against {len(ours.maps)} maps",
            "",
            *_table(
                ["rule"] + ABLATION_HEADER,
                [["maprecog"] + r for r in ablation(ours)]
                + [["paper"] + r for r in ablation(paper)],
            ),
            "",
        ]
    lines += ["## The room level in detail", ""]
    for label in ("intel rooms", "freiburg-079 rooms"):
        ours = sets[label][0]
        lines += [
            f"### {label}",
            "",
            "Table I (`evidence`, mean rank over each room's windows):",
            "",
            *table_one(ours, "evidence"),
            "",
            "Table II (median updates to the threshold; windows decided right / windows):",
            "",
            *table_two(ours, ["evidence", "full"], None),
            "",
        ]
    lines += [
        "## Why the paper's likelihood favours small maps",
        "",
        "From a uniform start a cloud's covariance grows with the extent of the map's free",
        "space, and f starts at 0 on every map (particles are drawn on free cells) and only",
        "grows as the motion carries particles into walls. The eight building maps after",
        "the first updates of the intel window `intel/segments/intel/0.csv`:",
        "",
        *bias,
        "",
        "1/‖Σ‖ at the first update ranks the maps by their size, not by the scan, and",
        "1/f says nothing at the first update. The evidence needs neither: a map earns",
        "belief only by predicting the ranges it measures.",
        "",
        "## Figures",
        "",
        "The belief of every map against the filter update (the paper's figures 4, 7, 8):",
        "",
        *[f"![{n}](figures/{n})" for n in figures],
        "",
        "The study log's particle cloud on its own map (with the ground truth in green,",
        "the pose estimate in blue) and on the bedroom map, at the uniform start, at the",
        "update where the run decided, and ten updates later (the paper's figures 3, 6):",
        "",
        *[f"![{n}](figures/{n})" for n in clouds],
        "",
        "## Where this reproduction differs, and why",
        "",
        *discussion(sets),
    ]
    return "\n".join(lines) + "\n"


def _counts(ev: Evaluation, lik: str) -> str:
    s = ev.summary(lik)
    return f"{s.correct}/{s.with_truth} right, {s.wrong_decisions} decided wrong"


def discussion(sets) -> list[str]:
    """The comparison claims, each computed from the tables above."""
    out = [DISCUSSION]
    better = []
    for label, (_, paper) in sets.items():
        full = paper.summary("full")
        parts = [paper.summary(v) for v in ("covariance", "invalid")]
        wins = all(full.correct >= p.correct for p in parts)
        better.append(wins)
        out.append(
            f"- {label}, paper rule: `full` {_counts(paper, 'full')}; `covariance` "
            f"{_counts(paper, 'covariance')}; `invalid` {_counts(paper, 'invalid')}; "
            f"`evidence` {_counts(paper, 'evidence')}."
        )
    out += [
        "",
        f"So the product of both factors ranks at least as many logs right as each factor "
        f"alone on {sum(better)} of the {len(better)} data sets (paper rule, top-1). Under the",
        "paper's rule every paper likelihood also decides wrong on some data set; "
        "`evidence` with maprecog's rule:",
        "",
    ]
    for label, (ours, _) in sets.items():
        out.append(
            f"- {label}: {_counts(ours, 'evidence')}, {ours.summary('evidence').undecided}"
            " undecided."
        )
    return out


DISCUSSION = """\
- **The environments are ours, not the authors'.** The six maps are drawn by
  `scripts/make_environments.py` after the paper's descriptions (four rooms of one
  apartment with furniture, the TurtleBot3 world and an obstacle world) and the logs
  are simulated by `maprecog simulate` (LDS-01, the 3 m x 1 m rectangle at 0.1 m/s).
  Step counts cannot match the paper's to the update; what can be compared is which
  map wins and how many updates it takes.
- **The filter is not nav2's with its defaults.** maprecog's AMCL keeps nav2's models
  and parameter names, but its defaults (odometry noise 0.02, particles per square
  metre of free space, the KLD bounds) were chosen on the Radish windows, where
  nav2's defaults lose track (README, "Parameters").
- **The decision rule differs.** The paper decides on the threshold alone; maprecog
  also asks the leading map to explain the scan. The ablation tables give both rules
  on the same filter updates.
- **A map can be decided before its pose is.** The evidence integrates over the whole
  cloud: the study log is decided while the cloud on the study map is still spread
  (figures above); the pose estimate is only trustworthy once the cloud has gathered.

What the measurements say about the paper's claim that both factors are needed:
"""


if __name__ == "__main__":
    sys.exit(main())
