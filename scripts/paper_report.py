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
import statistics
import sys
import time
from pathlib import Path

from maprecog.config import LIKELIHOODS, BeliefParams, RunParams
from maprecog.evaluate import Evaluation, evaluate, find_logs
from maprecog.io.atomic import atomic_write
from maprecog.io.mapserver import read_map, read_maps
from maprecog.io.registry import open_scans
from maprecog.plots import plot_beliefs
from maprecog.recognise import cloud_at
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
PAPER_RULE_MIN_FIT = -1000.0  # no fit check: the belief threshold alone decides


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


def covariance_bias(ev: Evaluation, log: str) -> list[str]:
    """||Sigma|| and f of every map at the first update of one log, against the free area."""
    from maprecog.recognise import recognise

    grids = read_maps([str(REPO / "maps")])
    params = dataclasses.replace(ev.params, belief=BeliefParams(stop=False))
    first = recognise(grids, open_scans(log), params).history[0]
    rows = []
    for g in sorted(grids, key=lambda g: g.free_area):
        m = first.maps[g.name]
        rows.append([g.name, f"{g.free_area:.1f}", f"{m.cov_norm:.2f}", f"{m.f:.3f}"])
    return _table(["map", "free area (m²)", "‖Σ‖ at update 1", "f at update 1"], rows)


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


def cloud_figures(params: RunParams, env: str, other: str, step: int) -> list[str]:
    names = []
    log = REPO / "scans" / f"{env}.csv"
    for map_name in (env, other):
        grid = read_map(REPO / "maps" / f"{map_name}.yaml")
        for k in (1, step):
            snap = cloud_at(grid, open_scans(log), k, params)
            name = f"cloud-{env}-log-on-{map_name}-step{k}.png"
            truth = snap.truth if map_name == env else None
            render_cloud(
                grid,
                snap.particles,
                FIGURES / name,
                pose=(snap.pose["x"], snap.pose["y"], snap.pose["theta"]),
                truth=truth,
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
    started = time.time()
    params = RunParams(seed=a.seed)
    paper_rule = dataclasses.replace(params, belief=BeliefParams(min_fit=PAPER_RULE_MIN_FIT))
    liks = list(LIKELIHOODS)

    def run(maps, scans, p):
        return evaluate([str(maps)], find_logs([scans], [".csv"]), p, liks, workers=a.workers)

    bundled = run(REPO / "maps", REPO / "scans", params)
    bundled_paper = run(REPO / "maps", REPO / "scans", paper_rule)
    rooms = {}
    for b in ("intel", "freiburg-079"):
        base = radish / b / "rooms"
        rooms[b] = (
            run(base / "maps", base / "segments", params),
            run(base / "maps", base / "segments", paper_rule),
        )
    study_steps = next(r.steps for r in bundled.runs_of("evidence") if r.truth == "study") or 3
    clouds = cloud_figures(params, "study", "bedroom", study_steps)
    beliefs = belief_figures(
        bundled,
        [
            (e, lik)
            for e in ("dining_room", "study", "obstacle_world")
            for lik in ("full", "evidence")
        ],
        "bundled",
    )
    f079 = rooms["freiburg-079"][0]
    worst = [r for r in f079.runs_of("evidence") if not r.correct][:1] or f079.runs_of("evidence")[
        :1
    ]
    room_figs = belief_figures(f079, [(_short(worst[0].log), "evidence")], "rooms")
    elapsed = time.time() - started
    text = render_report(bundled, bundled_paper, rooms, clouds, beliefs, room_figs, a, elapsed)
    with atomic_write(DOCS / "paper-reproduction.md", "w", encoding="utf-8") as handle:
        handle.write(text)
    print(
        f"wrote {DOCS / 'paper-reproduction.md'} and {len(clouds) + len(beliefs) + len(room_figs)}"
        f" figures in {elapsed:.0f} s"
    )
    return 0


def render_report(bundled, bundled_paper, rooms, clouds, beliefs, room_figs, a, elapsed) -> str:
    ev = bundled.summary("evidence")
    full = bundled.summary("full")
    lines = [
        '# Reproducing "Online Map Recognition using Bayesian Updates"',
        "",
        "Generated by `make report` (`python scripts/paper_report.py`, seed "
        f"{a.seed}, default parameters, {elapsed:.0f} s on this machine); do not edit by hand.",
        "Every number below is measured by `maprecog evaluate --likelihood all`; each",
        "likelihood is replayed on the same filter updates, so the variants differ only",
        "in the belief. Commands to get any table yourself:",
        "",
        "```",
        "maprecog evaluate --maps maps --scans scans --likelihood all",
        "maprecog evaluate --maps ../shared/datasets/radish/intel/rooms/maps \\",
        "    --scans ../shared/datasets/radish/intel/rooms/segments --likelihood all",
        "```",
        "",
        "## The bundled environments (the paper's six)",
        "",
        "Table I: the rank of every map (rows) on each environment's log (columns),",
        "with our default likelihood `evidence`; the paper reports every environment",
        "ranked first on its own map.",
        "",
        *table_one(bundled, "evidence"),
        "",
        "The same table with the paper's likelihood `full` = 1 / (f ‖Σ‖):",
        "",
        *table_one(bundled, "full"),
        "",
        "Table II: filter updates until the own map's belief reached 0.95 (`-`: never",
        "reached; `wrong`: another map reached it first). The paper's row is its Table II.",
        "",
        *table_two(bundled, ["evidence", "full", "covariance", "invalid"], PAPER_STEPS),
        "",
        "### The ablation",
        "",
        "Rows marked *paper rule* decide on the belief threshold alone (`--min-fit "
        f"{PAPER_RULE_MIN_FIT:g}`); the others use maprecog's rule, which also asks the",
        'leading map to explain the scan at two consecutive updates (README, "Deciding").',
        "",
        *_table(ABLATION_HEADER, ablation(bundled) + ablation(bundled_paper, "paper rule: ")),
        "",
    ]
    for b, (evb, evp) in rooms.items():
        lines += [
            f"## Room level: {b}",
            "",
            f"{len(evb.logs)} windows against the {len(evb.maps)} room maps of {b}.",
            "",
            *_table(ABLATION_HEADER, ablation(evb) + ablation(evp, "paper rule: ")),
            "",
            "Table I (`evidence`, mean rank over each room's windows):",
            "",
            *table_one(evb, "evidence"),
            "",
            "Table II (median updates to the threshold, windows decided right / windows):",
            "",
            *table_two(evb, ["evidence", "full"], None),
            "",
        ]
    lines += [
        "## Why the paper's likelihood behaves as it does",
        "",
        "From a uniform start the covariance of a map's cloud grows with the map's free",
        "area, and the fraction f of particles off free cells is near 0 everywhere",
        "(particles are drawn on free cells). At the first update of the study log:",
        "",
        *covariance_bias(bundled, str(REPO / "scans" / "study.csv")),
        "",
        "So 1/‖Σ‖ starts by favouring the smallest map whatever the scan says, and 1/f",
        "carries no information until the clouds have moved. The evidence (the filter's",
        "own p(z_t | z_1:t-1, map), with the beam model) is normalised over the measured",
        "ranges, so a map earns belief only by predicting the scans.",
        "",
        "## Figures",
        "",
        "Belief of every map against the filter update (the paper's figures 4, 7, 8):",
        "",
        *[f"![{n}](figures/{n})" for n in beliefs + room_figs],
        "",
        "Particle clouds of the study log on its own map and on the bedroom map, at the",
        "uniform start and at the update where the run decided (the paper's figures 3, 6);",
        "the green arrow is the ground truth, the blue one the filter's pose estimate:",
        "",
        *[f"![{n}](figures/{n})" for n in clouds],
        "",
        "## Where this reproduction differs, and why",
        "",
        DISCUSSION.format(
            ev_right=ev.correct,
            full_right=full.correct,
            n=ev.with_truth,
            ev_median=_fmt(ev.median_steps),
            full_median=_fmt(full.median_steps),
            paper_median=_fmt(float(statistics.median(PAPER_STEPS.values()))),
        ),
    ]
    return "\n".join(lines) + "\n"


DISCUSSION = """\
- **The environments are ours, not the authors'.** The six maps are drawn by
  `scripts/make_environments.py` after the paper's descriptions (four rooms of one
  apartment with furniture, the TurtleBot3 world and an obstacle world) and the logs
  are simulated by `maprecog simulate` (LDS-01, the 3 m x 1 m rectangle at 0.1 m/s).
  Step counts cannot match the paper's to the update; what can be compared is which
  map wins and the order of magnitude of the steps.
- **The paper's likelihood is not what maprecog uses by default.** On the bundled set
  `evidence` ranks {ev_right}/{n} logs first (median {ev_median} updates), `full`
  {full_right}/{n} (median {full_median}); the paper's Table II has a median of
  {paper_median}. The table above shows why `full` is fragile: its covariance factor
  starts out as a ranking by free area, and on the Radish windows (README) it
  decides on wrong buildings, as the paper's pipeline did.
- **Both factors of the paper's equation are needed** for `full` to work at all: in the
  ablation `covariance` alone and `invalid` alone are each worse than `full` in top-1
  accuracy or in undecided logs (the tables above, same filter updates). But the
  product is still beaten by the evidence, which needs neither.
- **The decision rule differs.** maprecog decides only when the leading map also
  explains the scan (mean log beam likelihood per beam >= log 0.4 at two consecutive
  updates). The *paper rule* rows show what the threshold alone gives on the same
  updates; the extra check costs updates and avoids confident wrong decisions.
- **AMCL differs from nav2's where nav2 fails on real data** (odometry noise 0.02,
  particles per square metre of free space, KLD bounds; README, "Parameters"). The
  paper ran nav2's defaults in simulation, where odometry is almost exact.
"""


if __name__ == "__main__":
    sys.exit(main())
