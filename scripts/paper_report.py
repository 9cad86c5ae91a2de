"""Write docs/paper-reproduction.md: the paper's tables, the ablation and figures, measured.

Runs ``maprecog evaluate`` (the library) with ``--likelihood all`` on the
bundled environments, under maprecog's defaults and under the paper's profile
(params/turtlebot3-paper.yaml with the paper's decision rule), and on the
Radish data beside the checkout; measures, where the paper's likelihood ranks
another map first, the clouds, covariances and f at the update where the maps
diverge; draws the figures into docs/figures/ and fills the numbers into the
report. Deterministic for a given seed. ``make report`` runs it.

Usage: python scripts/paper_report.py [--radish DIR] [--seed N] [--workers N] [--buildings]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from maprecog.belief import log_likelihood
from maprecog.config import LIKELIHOODS, BeliefParams, RunParams, read_params_file
from maprecog.evaluate import Evaluation, VariantRun, evaluate, find_logs, replay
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
PROFILE = REPO / "params" / "turtlebot3-paper.yaml"
PAPER_LIKELIHOODS = ("full", "covariance", "invalid")
# The paper's Table II, in the order the environments are listed in its text.
PAPER_STEPS = {
    "bedroom": 10,
    "study": 6,
    "garage": 7,
    "dining_room": 6,
    "turtle_world": 1,
    "obstacle_world": 1,
}
# The paper's Table I: every environment's own map ranked first.
PAPER_OWN_RANK = dict.fromkeys(PAPER_STEPS, 1)
# The drawn environments of commit cd05cb6's maps/ and scans/ (the sketches
# scripts/make_environments.py drew after the paper's text), measured on
# 2026-12-22 with this script's two settings, seed 0, and the library as it is
# with this report (the sensor model's range capped at the scan's range_max):
# per likelihood, top-1 right of 6 logs, median updates to a decision, decisions
# on a wrong map, on none of the maps, and undecided logs. To measure them again,
# in a folder holding `git archive cd05cb6 maps scans` and this repository's params/:
#   maprecog evaluate --maps maps --scans scans --likelihood all --json
#   maprecog evaluate --maps maps --scans scans --likelihood all --json \
#       --params params/turtlebot3-paper.yaml --decision-rule paper --min-fit -1000
BEFORE = {
    "maprecog defaults, maprecog rule": {
        "full": ("4/6", 10.5, 0, 0, 2),
        "covariance": ("3/6", 32, 0, 0, 3),
        "invalid": ("4/6", 11, 0, 0, 2),
        "evidence": ("6/6", 2.5, 0, 0, 0),
    },
    "paper profile, paper rule": {
        "full": ("4/6", 10.5, 2, 0, 0),
        "covariance": ("2/6", 32, 4, 0, 0),
        "invalid": ("4/6", 12.5, 2, 0, 0),
        "evidence": ("6/6", 1.5, 0, 1, 0),
    },
}
ABLATION_HEADER = [
    "likelihood",
    "top-1 right",
    "median steps",
    "wrong decisions",
    "none decisions",
    "undecided",
]


@dataclasses.dataclass(frozen=True)
class Setting:
    """A filter profile and a decision rule: how the report runs and judges a log."""

    label: str
    params: RunParams


def settings(seed: int) -> tuple[Setting, Setting]:
    """maprecog's defaults with its rule, and the paper's profile with the paper's rule."""
    defaults = Setting("maprecog defaults, maprecog rule", RunParams(seed=seed))
    paper_belief = BeliefParams(decision_rule="paper", min_fit=-1000.0)
    paper = Setting(
        "paper profile, paper rule",
        RunParams(amcl=read_params_file(PROFILE), belief=paper_belief, seed=seed),
    )
    return defaults, paper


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
    """The rank of every map (rows) on each environment's logs (columns), own map in bold."""
    t1, _ = evaluation_tables(ev, lik)
    envs = ev.environments()
    rows = []
    for m in ev.maps:
        rows.append(
            [f"**{m}**"] + [(f"**{_fmt(t1[e][m])}**" if e == m else t1[e][m]) for e in envs]
        )
    return _table(["map \\ log of"] + envs, rows)


def own_rank_rows(ev: Evaluation, label: str, liks) -> list[list]:
    """One row per likelihood: the rank of each environment's own map on its log."""
    rows = []
    for lik in liks:
        t1, _ = evaluation_tables(ev, lik)
        rows.append([f"{label}: {lik}"] + [t1[e][e] for e in ev.environments()])
    return rows


def steps_cell(t: dict) -> str:
    """A Table II cell: the median updates, with decided right / logs, or ``wrong``."""
    value = _fmt(t["median_steps"])
    if t["logs"] > 1:
        return value + f" ({t['decided_right']}/{t['logs']})"
    if t["decided_wrong"]:
        return "wrong"
    return value


def steps_rows(ev: Evaluation, label: str, liks) -> list[list]:
    """One row per likelihood: the updates until each environment's own map was decided."""
    rows = []
    for lik in liks:
        _, t2 = evaluation_tables(ev, lik)
        name = f"{label}: {lik}" if label else lik
        rows.append([name] + [steps_cell(t2[e]) for e in ev.environments()])
    return rows


def table_two(ev: Evaluation, liks: list[str], paper: dict | None) -> list[str]:
    envs = ev.environments()
    rows = [["paper (full)"] + [paper.get(e) for e in envs]] if paper else []
    rows += steps_rows(ev, "", liks)
    return _table(["likelihood"] + envs, rows)


def ablation(ev: Evaluation, label: str = "") -> list[list]:
    rows = []
    for lik in ev.variants:
        s = ev.summary(lik)
        acc = f"{s.correct}/{s.with_truth}"
        rows.append(
            [label + lik, acc, s.median_steps, s.wrong_decisions, s.none_decisions, s.undecided]
        )
    return rows


def before_table() -> list[str]:
    rows = [[label, lik, *row] for label, figures in BEFORE.items() for lik, row in figures.items()]
    return _table(["setting"] + ABLATION_HEADER, rows)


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
    """A belief-per-update figure of each wanted (log key, likelihood) run of ``ev``."""
    names = []
    for run in ev.runs:
        key = (Path(run.log).stem if tag.startswith("bundled") else _short(run.log), run.likelihood)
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


def cloud_figures(
    params: RunParams, env: str, maps: list[str], steps: list[int], tag: str = ""
) -> list[str]:
    """The log of ``env`` on each of ``maps``, at the given filter updates."""
    names = []
    log = REPO / "scans" / f"{env}.csv"
    for map_name in maps:
        grid = read_map(REPO / "maps" / f"{map_name}.yaml")
        for k in steps:
            snap = cloud_at(grid, open_scans(log), k, params)
            name = f"cloud{tag}-{env}-log-on-{map_name}-update{k}.png"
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


@dataclasses.dataclass(frozen=True)
class Divergence:
    """Where the paper's likelihood left a log's own map for another: what was measured."""

    env: str
    wrong: str
    update: int  # the first update from which ``wrong`` leads ``env`` to the end
    run: VariantRun
    rows: list[list]  # per map: f, ||Sigma||, the update's log 1/(f ||Sigma||), belief
    own: tuple[float, float]  # (f, ||Sigma||) of the own map at ``update``
    other: tuple[float, float]  # (f, ||Sigma||) of the wrong map at ``update``
    figures: list[str]


def divergence_update(beliefs: np.ndarray, own: int, wrong: int) -> int:
    """The 1-based update from which map ``wrong``'s belief stays above map ``own``'s."""
    behind = np.flatnonzero(beliefs[:, wrong] <= beliefs[:, own])
    return 1 if behind.size == 0 else int(behind[-1]) + 2


def divergence_rows(ev: Evaluation, run: VariantRun, wrong: str, k: int) -> list[list]:
    """Per map at update ``k`` of ``run``: f, ||Sigma||, the full log-likelihood, the belief."""
    record = ev.results[run.log].history[k - 1]
    rows = []
    for i, m in enumerate(ev.maps):
        step = record.maps[m]
        score = log_likelihood("full", step.f, step.cov_norm, step.log_evidence)
        rows.append(
            [
                f"**{m}**" if m in (run.truth, wrong) else m,
                f"{step.f:.4f}",
                f"{step.cov_norm:.4f}",
                f"{score:.2f}",
                f"{run.beliefs[k - 1, i]:.4f}",
            ]
        )
    return rows


def divergence(ev: Evaluation, setting: Setting, run: VariantRun) -> Divergence:
    """Where ``run``'s own map lost to the map ranked first: the maps and the two clouds."""
    wrong = run.ranking[0][0]
    k = divergence_update(run.beliefs, ev.maps.index(run.truth), ev.maps.index(wrong))
    record = ev.results[run.log].history[k - 1]
    own, other = record.maps[run.truth], record.maps[wrong]
    return Divergence(
        env=run.truth,
        wrong=wrong,
        update=k,
        run=run,
        rows=divergence_rows(ev, run, wrong, k),
        own=(own.f, own.cov_norm),
        other=(other.f, other.cov_norm),
        figures=cloud_figures(setting.params, run.truth, [run.truth, wrong], [k], "-paper"),
    )


def divergences(ev: Evaluation, setting: Setting, lik: str = "full") -> list[Divergence]:
    """Every log whose own map ``lik`` does not rank first, measured where it lost."""
    lost = [r for r in ev.runs_of(lik) if r.truth is not None and not r.correct]
    return [divergence(ev, setting, r) for r in lost]


def divergence_text(d: Divergence) -> list[str]:
    """The measurement of one divergence: what won, where, the table, the clouds."""
    factor = []
    if d.other[0] < d.own[0]:
        factor.append(f"a smaller f ({d.other[0]:.4f} against {d.own[0]:.4f})")
    if d.other[1] < d.own[1]:
        factor.append(f"a smaller ‖Σ‖ ({d.other[1]:.4f} against {d.own[1]:.4f})")
    why = " and ".join(factor) or "neither a smaller f nor a smaller ‖Σ‖ at that update"
    verdict = f"decided {d.run.winner} at update {d.run.steps}" if d.run.decided else "undecided"
    header = ["map", "f", "‖Σ‖", "log 1/(f ‖Σ‖)", "belief after"]
    return [
        f"### The {d.env} log: {d.wrong} ranked first",
        "",
        f"`full` ({verdict}). {d.wrong}'s belief leads {d.env}'s from update {d.update} to "
        f"the end; at that update {d.wrong}'s cloud has {why}. Every map at update "
        f"{d.update}:",
        "",
        *_table(header, d.rows),
        "",
        *[f"![{n}](figures/{n})" for n in d.figures],
        "",
    ]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--radish", default=str(REPO.parent / "shared" / "datasets" / "radish"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=0)
    ap.add_argument(
        "--buildings",
        action="store_true",
        help="also the ablation on the eight Radish buildings (32 logs, 8 min more)",
    )
    a = ap.parse_args()
    radish = Path(a.radish)
    if not radish.is_dir():
        print(f"error: {radish}: Radish data not found (use --radish)", file=sys.stderr)
        return 2
    FIGURES.mkdir(parents=True, exist_ok=True)
    for old in FIGURES.glob("*.png"):
        old.unlink()
    started = time.time()
    defaults, paper = settings(a.seed)
    params = defaults.params
    paper_rule = dataclasses.replace(params, belief=BeliefParams(decision_rule="paper"))

    def run(setting: Setting, maps: Path, scans) -> Evaluation:
        logs = find_logs(scans, [".csv"])
        print(f"evaluating {len(logs)} logs against {maps} ({setting.label})", file=sys.stderr)
        return evaluate(
            [str(maps)],
            logs,
            setting.params,
            list(LIKELIHOODS),
            workers=a.workers,
            keep_results=True,
        )

    def both(maps: Path, scans) -> tuple[Evaluation, Evaluation]:
        ours = run(defaults, maps, scans)
        return ours, under_rule(ours, paper_rule)

    bundled_paper = run(paper, REPO / "maps", [REPO / "scans"])
    sets = {"bundled": both(REPO / "maps", [REPO / "scans"])}
    for b in ("intel", "freiburg-079"):
        base = radish / b / "rooms"
        sets[f"{b} rooms"] = both(base / "maps", [base / "segments"])
    if a.buildings:
        sets["buildings"] = both(radish, sorted(radish.glob("*/segments")))
    bundled = sets["bundled"][0]
    diverged = divergences(bundled_paper, paper)
    shown = cloud_log(bundled)
    at = shown.run.steps or 3
    clouds = cloud_figures(
        params, shown.run.truth, [shown.run.truth, shown.other], [1, at, at + 10]
    )
    figures = all_belief_figures(sets, bundled_paper, diverged)
    bias = covariance_bias(params, radish, radish / "intel" / "segments" / "intel" / "0.csv")
    elapsed = time.time() - started
    report = Report(
        sets,
        bundled_paper,
        diverged,
        shown,
        clouds,
        undecided_fits(bundled),
        figures,
        bias,
        a.seed,
    )
    with atomic_write(DOCS / "paper-reproduction.md", "w", encoding="utf-8") as handle:
        handle.write(render_report(report))
    count = len(clouds) + len(figures) + sum(len(d.figures) for d in diverged)
    print(f"wrote docs/paper-reproduction.md and {count} figures ({elapsed / 60:.1f} min)")
    return 0


def all_belief_figures(sets: dict, bundled_paper: Evaluation, diverged) -> list[str]:
    """The belief figures: two bundled logs under each setting, every log `full` lost
    under the paper's profile, and a freiburg-079 room window `evidence` missed."""
    bundled = sets["bundled"][0]
    figures = belief_figures(
        bundled, [(e, "evidence") for e in ("study", "dining_room")], "bundled"
    )
    lost = [(d.env, "full") for d in diverged]
    figures += belief_figures(bundled_paper, [("study", "full"), *lost], "bundled-paper")
    f079 = sets["freiburg-079 rooms"][0]
    missed = [r for r in f079.runs_of("evidence") if not r.correct] or f079.runs_of("evidence")
    return figures + belief_figures(f079, [(_short(missed[0].log), "evidence")], "rooms")


def under_rule(ours: Evaluation, params: RunParams) -> Evaluation:
    """The same filter updates judged by another decision rule."""
    runs = [
        dataclasses.replace(
            replay(ours.results[r.log], r.likelihood, params), log=r.log, truth=r.truth
        )
        for r in ours.runs
    ]
    return dataclasses.replace(ours, runs=runs, params=params, results=None)


@dataclasses.dataclass(frozen=True)
class ShownLog:
    """A bundled log whose clouds are drawn, and the map ranked second on it."""

    run: VariantRun
    other: str


def cloud_log(ev: Evaluation, lik: str = "evidence") -> ShownLog:
    """The first log (the study's first) that ``lik`` decided right, else the study's."""
    runs = sorted(ev.runs_of(lik), key=lambda r: (r.truth != "study", r.log))
    right = [r for r in runs if r.decided and r.winner == r.truth] or runs
    run = right[0]
    return ShownLog(run, next(m for m, _ in run.ranking if m != run.truth))


def longest_streak(flags: list[bool]) -> int:
    """The most consecutive True values."""
    best = count = 0
    for flag in flags:
        count = count + 1 if flag else 0
        best = max(best, count)
    return best


def undecided_fits(ev: Evaluation, lik: str = "evidence") -> list[list]:
    """Per log ``lik`` left undecided: the own map's belief and how well it explained the scans.

    maprecog's rule decides only once the leading map's fit (best mean log beam
    likelihood per beam) reaches min_fit at explained_updates consecutive updates.
    """
    belief = ev.params.belief
    rows = []
    for run in ev.runs_of(lik):
        if run.decided or run.truth is None:
            continue
        own = ev.maps.index(run.truth)
        fits = [record.maps[run.truth].fit for record in ev.results[run.log].history]
        explained = [fit >= belief.min_fit for fit in fits]
        rows.append(
            [
                run.truth,
                run.rank_of(run.truth),
                f"{run.beliefs[-1, own]:.4f}",
                f"{max(fits):.3f}",
                f"{sum(explained)}/{len(fits)}",
                longest_streak(explained),
            ]
        )
    return rows


def unexplained_text(r: Report) -> list[str]:
    if not r.unexplained:
        return []
    belief = r.sets["bundled"][0].params.belief
    header = [
        "log",
        "own map's rank",
        "its belief at the end",
        "its best fit",
        f"updates with fit >= {belief.min_fit:.3f}",
        "longest run of them",
    ]
    return [
        "## Where maprecog's rule leaves a log undecided",
        "",
        "`evidence` under maprecog's defaults and rule left these bundled logs undecided.",
        "The rule decides once the leading map's belief reaches 0.95 and its fit (the",
        f"best mean log beam likelihood per beam) is at least {belief.min_fit:.3f}"
        f" (log {math.exp(belief.min_fit):g}) at {belief.explained_updates} consecutive"
        " updates; per log, the own map and its fits over the whole log:",
        "",
        *_table(header, r.unexplained),
        "",
    ]


@dataclasses.dataclass(frozen=True)
class Report:
    """Everything the report shows, measured."""

    sets: dict  # label -> (maprecog defaults and rule, the same updates under the paper rule)
    bundled_paper: Evaluation  # the bundled logs under the paper's profile and rule
    diverged: list[Divergence]
    shown: ShownLog  # the log whose clouds the figures show
    clouds: list[str]
    unexplained: list[list]  # undecided_fits of the bundled logs
    figures: list[str]
    bias: list[str]
    seed: int


def render_report(r: Report) -> str:
    bundled = r.sets["bundled"][0]
    paper_ev = r.bundled_paper
    envs = bundled.environments()
    profile_label = "paper profile, paper rule"
    defaults_label = "maprecog defaults, maprecog rule"
    lines = [
        '# Reproducing "Online Map Recognition using Bayesian Updates"',
        "",
        f"Generated by `make report` (`python scripts/paper_report.py`, seed {r.seed}); do not",
        "edit by hand.",
        "Every number below is measured by `maprecog evaluate --likelihood all`, which",
        "replays each likelihood on the same filter updates, so the variants differ only in",
        "the belief. Two settings are measured on the bundled environments:",
        "",
        "- *paper profile, paper rule*: the TurtleBot3 AMCL settings the paper's robot ran",
        "  (`params/turtlebot3-paper.yaml`: 500-3000 particles, `pf_err` 0.02, 180 beams,",
        "  `z_hit` 0.5, `z_rand` 0.5, `alpha1`-`alpha4` 0.1, gates 0.2 m / 0.2 rad, a fixed",
        "  particle budget) and the paper's decision rule, the belief threshold alone;",
        "- *maprecog defaults, maprecog rule*: maprecog's own filter defaults, and a decision",
        "  only once the leading map also explains the scan (mean log beam likelihood per",
        f"  beam >= log {math.exp(BeliefParams().min_fit):g} at two consecutive updates).",
        "",
        "To get any of the tables yourself:",
        "",
        "```",
        "maprecog evaluate --maps maps --scans scans --likelihood all \\",
        "    --params params/turtlebot3-paper.yaml --decision-rule paper --min-fit -1000",
        "maprecog evaluate --maps maps --scans scans --likelihood all",
        "maprecog evaluate --maps ../shared/datasets/radish/intel/rooms/maps \\",
        "    --scans ../shared/datasets/radish/intel/rooms/segments --likelihood all",
        "maprecog evaluate --maps ../shared/datasets/radish --likelihood all \\",
        "    $(for s in ../shared/datasets/radish/*/segments; do echo --scans $s; done)",
        "```",
        "",
        "The likelihoods: `full` = 1 / (f ‖Σ‖) is the paper's equation 2, `covariance` =",
        "1 / ‖Σ‖ and `invalid` = 1 / f its two ablations, `evidence` maprecog's default, the",
        "filter's own marginal likelihood of the scan p(z_t | z_1:t-1, map). f is the",
        "share of particles off free cells, (n + 1) / (N + 1); ‖Σ‖ the norm of the",
        "diagonal of the pose covariance.",
        "",
        "## The bundled environments (the paper's six)",
        "",
        *ENVIRONMENTS,
        "",
        "### Table I",
        "",
        "The rank of each environment's own map on its log (1: ranked first), the paper's",
        "Table I first:",
        "",
        *_table(
            ["setting: likelihood"] + envs,
            [["paper: full"] + [PAPER_OWN_RANK.get(e) for e in envs]]
            + own_rank_rows(paper_ev, profile_label, PAPER_LIKELIHOODS)
            + own_rank_rows(bundled, defaults_label, LIKELIHOODS),
        ),
        "",
        "The rank of every map (rows) on each environment's log (columns), with the",
        "paper's likelihood `full` under the paper's profile and rule:",
        "",
        *table_one(paper_ev, "full"),
        "",
        "With `evidence` under maprecog's defaults and rule:",
        "",
        *table_one(bundled, "evidence"),
        "",
        "### Table II",
        "",
        "Filter updates until the own map's belief reached 0.95 and the run decided",
        "(`-`: never decided; `wrong`: decided on another map, or on none of them):",
        "",
        *_table(
            ["setting: likelihood"] + envs,
            [["paper: full"] + [PAPER_STEPS.get(e) for e in envs]]
            + steps_rows(paper_ev, profile_label, LIKELIHOODS)
            + steps_rows(bundled, defaults_label, LIKELIHOODS),
        ),
        "",
        "### The ablation on the bundled environments",
        "",
        "The same filter updates judged by both rules (the profile sets the filter, the",
        "rule only the decision; median steps over every decided log, right or wrong):",
        "",
        *_table(
            ["setting"] + ABLATION_HEADER,
            [[profile_label] + row for row in ablation(paper_ev)]
            + [[defaults_label] + row for row in ablation(bundled)]
            + [["maprecog defaults, paper rule"] + row for row in ablation(r.sets["bundled"][1])],
        ),
        "",
        "### Before: the drawn environments",
        "",
        "The same measurement on the six environments this repository bundled before,",
        "drawn by hand after the paper's text (commit `cd05cb6`):",
        "",
        *before_table(),
        "",
        "## Where the paper's likelihood ranks another map first",
        "",
        *divergence_intro(r.diverged),
        *[line for d in r.diverged for line in divergence_text(d)],
        *unexplained_text(r),
        "## The ablation on the Radish data sets",
        "",
        "maprecog's defaults; *maprecog rule* and *paper rule* judge the same filter",
        "updates.",
        "",
    ]
    for label, (ours, paper) in list(r.sets.items())[1:]:
        lines += [
            f"### {label}: {len(ours.logs)} logs against {len(ours.maps)} maps",
            "",
            *_table(
                ["rule"] + ABLATION_HEADER,
                [["maprecog"] + row for row in ablation(ours)]
                + [["paper"] + row for row in ablation(paper)],
            ),
            "",
        ]
    if "buildings" not in r.sets:
        lines += [
            "The eight buildings (32 logs against 8 maps) take about 8 min more and are left",
            "out of `make report`: `python scripts/paper_report.py --buildings` adds them.",
            "",
        ]
    lines += ["## The room level in detail", ""]
    for label in ("intel rooms", "freiburg-079 rooms"):
        ours = r.sets[label][0]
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
        *r.bias,
        "",
        "1/‖Σ‖ at the first update ranks the maps by their size, not by the scan, and",
        "1/f says nothing at the first update. The evidence needs neither: a map earns",
        "belief only by predicting the ranges it measures.",
        "",
        "## Figures",
        "",
        "The belief of every map against the filter update (the paper's figures 4, 7, 8;",
        "`bundled-paper`: under the paper's profile and rule, `bundled`: maprecog's",
        "defaults):",
        "",
        *[f"![{n}](figures/{n})" for n in r.figures],
        "",
        *cloud_caption(r.shown),
        "",
        *[f"![{n}](figures/{n})" for n in r.clouds],
        "",
        "## Where this reproduction differs, and why",
        "",
        *discussion(r),
    ]
    return "\n".join(lines) + "\n"


def cloud_caption(shown: ShownLog) -> list[str]:
    env, run = shown.run.truth, shown.run
    when = (
        f"at update {run.steps}, where `evidence` decided,"
        if run.decided
        else "at update 3 (`evidence` left this log undecided),"
    )
    return [
        f"The {env} log's particle cloud under maprecog's defaults on its own map (with the",
        f"ground truth in green, the pose estimate in blue) and on the {shown.other} map",
        f"(ranked second), at the uniform start, {when} and ten updates later (the",
        "paper's figures 3, 6):",
    ]


ENVIRONMENTS = [
    "`make maps` (`scripts/make_environments.py`) makes them from the public maps of the",
    "paper's Gazebo worlds: the bedroom, study, garage and dining room are cut from the",
    "AWS RoboMaker small house map, each as mapped from inside the room (what a 3.5 m",
    "lidar sees from its free space, doorways included; the rest unknown), and",
    "`turtle_world` is the TurtleBot3 world map. No public map of the obstacle world",
    "exists: `obstacle_world` is drawn. The logs are the paper's drive (a 3 m x 1 m",
    "rectangle at 0.1 m/s, LDS-01 with range noise, dropouts and odometry drift),",
    "simulated on the whole house map, so the lidar sees through doorways as in Gazebo.",
    "Which room is which, the sources and their licences: `maps/NOTICE.md`.",
]


def divergence_intro(diverged: list[Divergence]) -> list[str]:
    if not diverged:
        return [
            "Under the paper's profile and rule `full` ranks every environment's own map",
            "first: nothing to measure.",
            "",
        ]
    return [
        "For every log whose own map `full` does not rank first under the paper's profile",
        "and rule: the update from which the winning map's belief stays above the own",
        "map's, f and ‖Σ‖ of every map at that update (the update's log-likelihood under",
        "`full` is log 1/(f ‖Σ‖); the belief multiplies by it), and the two clouds then.",
        "",
    ]


def _counts(ev: Evaluation, lik: str) -> str:
    s = ev.summary(lik)
    return (
        f"{s.correct}/{s.with_truth} right, {s.wrong_decisions} decided wrong,"
        f" {s.none_decisions} on none of the maps"
    )


def closing_rows(r: Report) -> list[list]:
    """Per environment: the paper's rank and steps, beside full (profile) and evidence."""
    bundled = r.sets["bundled"][0]
    full_t1, full_t2 = evaluation_tables(r.bundled_paper, "full")
    evid_t1, evid_t2 = evaluation_tables(bundled, "evidence")
    return [
        [
            e,
            PAPER_OWN_RANK.get(e),
            full_t1[e][e],
            evid_t1[e][e],
            PAPER_STEPS.get(e),
            steps_cell(full_t2[e]),
            steps_cell(evid_t2[e]),
        ]
        for e in bundled.environments()
    ]


def divergence_summary(diverged: list[Divergence]) -> list[str]:
    """Which factor of 1/(f ||Sigma||) favoured the winner where the own map lost."""
    if not diverged:
        return []
    by_f = [d.env for d in diverged if d.other[0] < d.own[0]]
    by_cov = [d.env for d in diverged if d.other[1] < d.own[1]]
    return [
        f"Where `full` ranked another map first ({len(diverged)} logs, measured above), the"
        f" winning map's cloud had the smaller f at the update where it took the lead on"
        f" {len(by_f)} ({', '.join(by_f) or 'none'}) and the smaller ‖Σ‖ on {len(by_cov)}"
        f" ({', '.join(by_cov) or 'none'}).",
        "",
    ]


def discussion(r: Report) -> list[str]:
    """The comparison claims, each computed from the tables above."""
    full = r.bundled_paper.summary("full")
    evidence = r.sets["bundled"][0].summary("evidence")
    out = [
        DISCUSSION,
        "The paper against this reproduction, environment by environment (Table I: rank",
        "of the own map; Table II: updates to the decision):",
        "",
        *_table(
            [
                "environment",
                "rank: paper",
                "rank: full, paper profile",
                "rank: evidence, defaults",
                "steps: paper",
                "steps: full, paper profile",
                "steps: evidence, defaults",
            ],
            closing_rows(r),
        ),
        "",
        f"`full` under the paper's profile and rule ranks {full.correct} of {full.with_truth}"
        f" environments first (the paper: 6 of 6), decides {full.wrong_decisions} on a wrong"
        f" map, in a median of {_fmt(full.median_steps)} updates (the paper:"
        f" {_fmt(float(statistics.median(PAPER_STEPS.values())))});"
        f" `evidence` under maprecog's defaults ranks {evidence.correct} of"
        f" {evidence.with_truth} first, decides {evidence.wrong_decisions} on a wrong map,"
        f" {evidence.none_decisions} on none of the maps and leaves {evidence.undecided}"
        " undecided, in a median of"
        f" {_fmt(evidence.median_steps)} updates.",
        "",
        *divergence_summary(r.diverged),
        "What the measurements say about the paper's claim that both factors are needed:",
        "",
        f"- bundled, paper profile and rule: `full` {_counts(r.bundled_paper, 'full')};"
        f" `covariance` {_counts(r.bundled_paper, 'covariance')}; `invalid`"
        f" {_counts(r.bundled_paper, 'invalid')}.",
    ]
    better = []
    for label, (_, paper) in r.sets.items():
        full_s = paper.summary("full")
        parts = [paper.summary(v) for v in ("covariance", "invalid")]
        better.append(all(full_s.correct >= p.correct for p in parts))
        out.append(
            f"- {label}, maprecog defaults, paper rule: `full` {_counts(paper, 'full')};"
            f" `covariance` {_counts(paper, 'covariance')}; `invalid`"
            f" {_counts(paper, 'invalid')}; `evidence` {_counts(paper, 'evidence')}."
        )
    out += [
        "",
        f"Under maprecog's defaults and the paper's rule the product of both factors ranks"
        f" at least as many logs right as each factor alone on {sum(better)} of the"
        f" {len(better)} data sets (top-1). `evidence` with maprecog's defaults and rule:",
        "",
    ]
    for label, (ours, _) in r.sets.items():
        out.append(
            f"- {label}: {_counts(ours, 'evidence')}, {ours.summary('evidence').undecided}"
            " undecided."
        )
    return out


DISCUSSION = """\
- **The maps are the public Gazebo maps, not the authors' own.** The authors'
  gmapping maps of the rooms (2048 x 2048 cells) are not public; these are cut from
  the house map as a mapping run from inside each room would see it, and the logs are
  simulated by maprecog, not recorded in Gazebo. Which map wins can be compared; step
  counts only roughly.
- **The filter.** The paper's profile is the TurtleBot3 launch file's AMCL; maprecog's
  defaults differ where nav2's values lose track on the Radish windows (odometry noise
  0.02 instead of 0.1, 60 beams, `z_hit` 0.95, a particle budget per square metre of
  free space; README, "Parameters"). Both are measured above on the same logs.
- **The decision rule.** The paper decides on the threshold alone; maprecog also asks
  the leading map to explain the scan. The ablation tables give both rules on the same
  filter updates.
- **A map can be decided before its pose is.** The evidence integrates over the whole
  cloud: a log can be decided while the cloud on its map is still spread (the cloud
  figures); the pose estimate is only trustworthy once the cloud has gathered.
"""


if __name__ == "__main__":
    sys.exit(main())
