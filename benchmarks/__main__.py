"""Every benchmark in one command: ``python -m benchmarks`` (what ``make bench`` runs).

Each benchmark runs as its own process, with the arguments that give the figures recorded in
docs/benchmarks.md, one after the other (never two at once: they would measure each other).
``--list`` shows them; naming some runs only those. The long reliability runs have their own
command (``make reliability``).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time

BENCHMARKS: dict[str, list[str]] = {
    "served": ["benchmarks.served"],
    "decode": ["benchmarks.decode"],
    "sim_round": ["benchmarks.sim_round", "--time-scale", "1"],
    "sim_speed": ["benchmarks.sim_speed", "--time-scale", "1000"],
    "round_duration": ["benchmarks.round_duration", "--time-scale", "1", "--polls", "20"],
    "http_positions": ["benchmarks.http_positions"],
    "store_commit": ["benchmarks.store_commit"],
    "estimator_real": ["benchmarks.estimator_accuracy", "real"],
    "estimator_paper": ["benchmarks.estimator_accuracy", "paper", "--trials", "8"],
    "biased_sensor": ["benchmarks.biased_sensor"],
    "reciprocal_gains": ["benchmarks.reciprocal_gains"],
    "estimator_coverage": ["benchmarks.estimator_accuracy", "coverage", "--trials", "8"],
    "peers": ["benchmarks.peers"],
    "suite": ["benchmarks.suite"],
    "anchored_gap": ["benchmarks.anchored_gap"],
    "channels_locate": ["benchmarks.channels_locate", "--seeds", "20"],
    "optima_mean": ["benchmarks.optima_mean", "--trials", "50", "--seeds", "20"],
    "solver_choice": ["benchmarks.solver_choice"],
    "channels_bound": ["benchmarks.channels_bound", "--seeds", "30"],
    "channels": ["benchmarks.channels", "--seeds", "8", "--equal-polls-seeds", "2", "--time-scale", "10"],
    "coverage_tail": ["benchmarks.coverage_tail", "--sizes", "10", "20", "30", "--trials", "20"],
    "recursive_speed": ["benchmarks.recursive_speed"],
    "stream_follow": ["benchmarks.stream_follow"],
    "recursive_coverage": ["benchmarks.recursive_coverage"],
    "recursive_admission": ["benchmarks.recursive_admission", "40", "100", "160", "--seeds", "4,5"],
    "recursive_relinearize": ["benchmarks.recursive_relinearize", "start", "4"],
    "speed": ["benchmarks.speed", "1000", "2000", "10000"],
    "page_draw": ["benchmarks.page_draw"],
}


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__)
    parser.add_argument("names", nargs="*", metavar="NAME", help="run only these (see --list)")
    parser.add_argument("--list", action="store_true", help="list the benchmarks and their commands")
    args = parser.parse_args(argv)
    if args.list:
        for name, cmd in BENCHMARKS.items():
            print(f"{name:20} python -m {' '.join(cmd)}")
        return 0
    unknown = [name for name in args.names if name not in BENCHMARKS]
    if unknown:
        parser.error(f"unknown benchmark(s) {', '.join(unknown)}; --list shows them")
    failed: list[str] = []
    for name in args.names or list(BENCHMARKS):
        cmd = [sys.executable, "-m", *BENCHMARKS[name]]
        print(f"\n== {name}: {' '.join(cmd[1:])}", flush=True)
        start = time.perf_counter()
        code = subprocess.run(cmd, check=False).returncode
        print(f"== {name}: exit {code} after {time.perf_counter() - start:.1f} s", flush=True)
        if code != 0:
            failed.append(name)
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
