"""maprecog's speed, side by side with nav2's AMCL, in one markdown table.

Every figure is measured in this run, as a median of repeats, and set against
another figure of the same run (nav2, one thread, a smaller case), so the ratios
carry over between machines where the absolute times do not. Sections, one module
each (each also runs alone: ``python benchmarks/bench_kernels.py [--quick]``):

1. ``bench_update``: full filter update, beam model, 60 beams, fixed N: maprecog vs
   nav2 ``amcl``
2. ``bench_kernels``: the likelihood-field sensor kernel alone (ns per particle-beam),
   1 vs 2 threads; the kernel a run calls against nav2's plain one on a large map;
   the full likelihood-field update
3. ``bench_resample``: resampling + KLD on a spread and on a converged cloud
4. ``bench_recognition``: one recognition step against the number of candidate maps,
   1 vs 2 threads, after the host's own 2-thread ceilings (two copies of an
   arithmetic-only loop, and of the likelihood-field kernel, which shows when the
   host puts both CPUs on one core)
5. ``bench_process``: ``maprecog run`` as a process: cold vs warm numba cache, peak
   memory vs map size

After the table, the project's performance targets that the run measured, each
with its figure and whether it was met.

    python benchmarks/bench.py [--quick] [--only 1,3]

Do not trust the figures while another job loads the machine: the header shows
the load average at the start and the end. Benchmarks are not tests: nothing
here asserts, and a missed target does not change the exit status.
"""

from __future__ import annotations

import argparse

from bench_kernels import kernel_rows
from bench_process import process_rows
from bench_recognition import recognition_rows
from bench_resample import resample_rows
from bench_update import full_update_rows
from harness import Building, Row, Settings, load_average, print_report


def parse_sections(text: str | None) -> set[int]:
    if not text:
        return {1, 2, 3, 4, 5}
    return {int(part) for part in text.split(",") if part.strip()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="few repeats: a smoke run")
    parser.add_argument("--only", metavar="1,3", help="comma-separated sections to run")
    args = parser.parse_args()
    settings = Settings.make(args.quick)
    sections = parse_sections(args.only)
    load_at_start = load_average()
    rows: list[Row] = []
    if sections & {1, 2, 3}:
        building = Building.warmed(settings)
        if 1 in sections:
            rows += full_update_rows(settings, building)
        if 2 in sections:
            rows += kernel_rows(settings, building)
        if 3 in sections:
            rows += resample_rows(settings, building)
    if 4 in sections:
        rows += recognition_rows(settings)
    if 5 in sections:
        rows += process_rows(settings)
    print_report(rows, args.quick, load_at_start, building=True)


if __name__ == "__main__":
    main()
