"""The positions users get: a real daemon round over every simulated scenario, scored.

For each scenario and seed: ``snapd run --serial sim://SCENARIO?seed=K&time_scale=X`` as its own
process (the scenario's own calibration, as a user of the simulator gets it), one round of
``--polls`` polls started over the HTTP API, its final positions read back from
``GET /api/v1/rounds/{id}/positions``, its samples from the store (what ``snapd export`` writes).
Each served layout is scored by its RMS error after the best rigid alignment (with reflection)
against the scenario's truth, beside

- the relative Cramer-Rao bound of the scenario's own calibration on that round's links: one
  link per unordered pair with a sample in the round, slope a (n_p = -a/10), std sigma_db, no
  offsets, at the true layout (RMS over the sensors);
- an oracle on the same samples: maximum likelihood with the scenario's calibration, started at
  the truth, plain least squares, no offsets;
- ``snapd locate`` on the same samples with the same calibration in this process (it must give
  the served positions: the largest difference is printed).

Scenarios run as the daemon would (``offline`` ones, measurements only, are listed and skipped;
``mobile``'s sensors move during a round, which a static score does not describe: skipped).

    python -m benchmarks.served [--scenarios office hall ...] [--seeds 1 2 3] [--polls 10]
        [--time-scale X] [--hall-time-scale X] [--save-samples DIR]

``--save-samples DIR`` writes each round's samples as ``DIR/SCENARIO-SEED.csv`` (a measurements
CSV, what ``snapd export`` writes): rounds differ from run to run (the daemon's timing), so a row
can be studied offline with ``snapd locate`` on its own samples.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from dataclasses import dataclass
from pathlib import Path
from typing import Any

# snapd locate and the daemon's worker solve with one BLAS thread; so does this comparison (set
# before numpy is imported; a thread count the user set is kept).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from benchmarks.estimator_accuracy import oracle
from snapd.config import EstimatorSettings
from snapd.estimator import Calibration, Measurements, locate
from snapd.estimator.coordinates import aligned_rmse
from snapd.estimator.uncertainty import fisher_information, relative_bound
from snapd.formats import write_measurements_csv
from snapd.sim import load_scenario
from snapd.sim.scenario import builtin_scenarios
from snapd.store import Store

TARGET = 1.5  # issue 12: served RMSE <= 1.5 x the bound in every dBm scenario


@dataclass(frozen=True)
class Row:
    scenario: str
    seed: int
    unit: str
    sensors: int
    pairs: int
    served_m: float
    bound_m: float
    oracle_m: float
    offline_diff_m: float
    round_s: float


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


def _get(base: str, path: str) -> Any:
    with urllib.request.urlopen(base + path, timeout=30) as resp:
        return json.load(resp)


def _post(base: str, path: str, body: dict[str, Any]) -> Any:
    req = urllib.request.Request(
        base + path, data=json.dumps(body).encode(), headers={"Content-Type": "application/json"}
    )
    with urllib.request.urlopen(req, timeout=30) as resp:
        return json.load(resp)


def daemon_round(
    scenario: str, seed: int, polls: int, time_scale: float, folder: Path
) -> tuple[dict[str, Any], Calibration, list[Any], float]:
    """One round of a real daemon: its final positions, its calibration, its samples, its wall time."""
    port = _free_port()
    base = f"http://127.0.0.1:{port}/api/v1"
    log = (folder / "snapd.log").open("wb")
    env = {k: v for k, v in os.environ.items() if k != "JOURNAL_STREAM"}
    url = f"sim://{scenario}?time_scale={time_scale}&seed={seed}"
    cmd = [sys.executable, "-m", "snapd.cli", "run", "--serial", url, "--listen", f"127.0.0.1:{port}"]
    proc = subprocess.Popen(
        [*cmd, "--state-dir", str(folder / "state")], stdout=log, stderr=subprocess.STDOUT, env=env
    )
    try:
        expected = len(load_scenario(scenario).node_ids)
        deadline = time.monotonic() + 120
        known = 0
        while time.monotonic() < deadline:  # discovery: every sensor, or what it found when it settles
            if proc.poll() is not None:
                raise RuntimeError(f"snapd exited with {proc.returncode}: see {folder / 'snapd.log'}")
            with contextlib.suppress(urllib.error.URLError, ConnectionError):
                known = len(_get(base, "/nodes")["nodes"])
                if known >= expected:
                    break
            time.sleep(0.5)
        started = time.monotonic()
        round_id = _post(base, "/rounds", {"polls": polls})["id"]
        while True:
            state = _get(base, f"/rounds/{round_id}")["state"]
            if state in ("complete", "stopped", "failed"):
                break
            if proc.poll() is not None:
                raise RuntimeError(f"snapd exited with {proc.returncode}: see {folder / 'snapd.log'}")
            time.sleep(1.0)
        wall = time.monotonic() - started
        if state != "complete":
            raise RuntimeError(f"{scenario} seed {seed}: round {round_id} ended {state}")
        served = _get(base, f"/rounds/{round_id}/positions")
        used = served.get("calibration") or {}
        if used.get("source") != "scenario":
            raise RuntimeError(
                f"{scenario}: the round used a {used.get('source')} calibration, not the scenario's"
            )
        calibration = load_scenario(scenario).calibration
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=30)
        log.close()
    with Store.open(folder / "state", readonly=True) as store:
        samples = list(store.iter_samples(round_id))
    return served, calibration, samples, wall


def score(scenario: str, seed: int, polls: int, time_scale: float, save: Path | None = None) -> Row:
    sc = load_scenario(scenario)
    with tempfile.TemporaryDirectory(prefix=f"served-{scenario}-") as tmp:
        served, cal, samples, wall = daemon_round(scenario, seed, polls, time_scale, Path(tmp))
    if save is not None:
        save.mkdir(parents=True, exist_ok=True)
        write_measurements_csv(save / f"{scenario}-{seed}.csv", samples)
    truth = sc.truth()
    ids = [int(n["id"]) for n in served["nodes"] if int(n["id"]) in truth]
    index = {k: i for i, k in enumerate(ids)}
    T = np.array([truth[k] for k in ids])
    S = np.array([[n["x"], n["y"]] for n in served["nodes"] if int(n["id"]) in index])
    pairs = sorted({(min(s.tx, s.rx), max(s.tx, s.rx)) for s in samples if s.tx in index and s.rx in index})
    i = np.array([index[a] for a, _ in pairs], dtype=np.intp)
    j = np.array([index[b] for _, b in pairs], dtype=np.intp)
    bound = relative_bound(fisher_information(T, i, j, cal.a, cal.sigma_db), T)
    bound_m = float(np.sqrt((bound**2).mean()))
    meas = Measurements.from_samples(samples, cal)
    order = [index[int(k)] for k in meas.node_ids if int(k) in index]
    truth_in_meas = T[order]
    oracle_xy = oracle(meas, cal, truth_in_meas)
    oracle_m = aligned_rmse(oracle_xy, truth_in_meas)
    offline = locate(samples, cal, options=EstimatorSettings().locate_options()).by_id()
    diff = max(max(abs(offline[k].x - x), abs(offline[k].y - y)) for k, (x, y) in zip(ids, S, strict=True))
    return Row(
        scenario=scenario,
        seed=seed,
        unit=cal.unit,
        sensors=len(ids),
        pairs=len(pairs),
        served_m=aligned_rmse(S, T),
        bound_m=bound_m,
        oracle_m=oracle_m,
        offline_diff_m=float(diff),
        round_s=wall,
    )


def _load() -> str:
    one, five, _ = os.getloadavg()
    return f"load {one:.1f} (5 min {five:.1f}) on {os.cpu_count()} cores"


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.served", description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenarios", nargs="*", help="default: every built-in scenario a daemon can run")
    parser.add_argument("--seeds", nargs="*", type=int, default=[1, 2, 3])
    parser.add_argument("--polls", type=int, default=10, help="polls per peer in the round (default 10)")
    parser.add_argument(
        "--time-scale", type=float, default=50.0, help="the simulator's speed-up (default 50)"
    )
    parser.add_argument(
        "--hall-time-scale", type=float, default=400.0, help="the hall's (100 sensors; default 400)"
    )
    parser.add_argument(
        "--save-samples", type=Path, help="write each round's samples to DIR/SCENARIO-SEED.csv"
    )
    args = parser.parse_args(argv)
    names = args.scenarios or builtin_scenarios()
    unknown = sorted(set(names) - set(builtin_scenarios()))
    if unknown:
        parser.error(f"unknown scenario(s) {', '.join(unknown)}; built in: {', '.join(builtin_scenarios())}")
    if args.polls < 1 or any(s < 0 for s in args.seeds):
        parser.error("--polls must be >= 1 and seeds >= 0")
    print(f"served positions: one daemon round of {args.polls} polls per scenario and seed; {_load()}")
    print(
        f"  {'scenario':11s} {'seed':>4s} {'unit':>4s} {'N':>4s} {'pairs':>5s} {'served m':>8s} {'bound m':>7s}"
        f" {'ratio':>6s} {'oracle m':>8s} {'o/bound':>7s} {'locate diff m':>13s} {'round s':>7s}"
    )
    rows: list[Row] = []
    for name in names:
        sc = load_scenario(name)
        if sc.offline:
            print(f"  {name:11s} skipped: offline (measurements only, no daemon round)")
            continue
        if any(n.path for n in sc.nodes):
            print(f"  {name:11s} skipped: its sensors move during a round (no static truth to score)")
            continue
        scale = args.hall_time_scale if len(sc.nodes) > 50 else args.time_scale
        for seed in args.seeds:
            row = score(name, seed, args.polls, scale, args.save_samples)
            rows.append(row)
            ratio = row.served_m / row.bound_m
            print(
                f"  {row.scenario:11s} {row.seed:4d} {row.unit:>4s} {row.sensors:4d} {row.pairs:5d}"
                f" {row.served_m:8.3f} {row.bound_m:7.3f} {ratio:6.2f} {row.oracle_m:8.3f}"
                f" {row.oracle_m / row.bound_m:7.2f} {row.offline_diff_m:13.1e} {row.round_s:7.1f}",
                flush=True,
            )
    print(f"  target: served <= {TARGET} x bound in every dBm scenario")
    for name in dict.fromkeys(r.scenario for r in rows):
        mine = [r for r in rows if r.scenario == name]
        ratios = [r.served_m / r.bound_m for r in mine]
        median = float(np.median(ratios))
        met = all(x <= TARGET for x in ratios)
        unit = mine[0].unit
        verdict = ("met" if met else "missed") if unit == "dbm" else "(adc: not a target)"
        print(
            f"  {name:11s} median ratio {median:5.2f} (max {max(ratios):5.2f}),"
            f" oracle median {float(np.median([r.oracle_m / r.bound_m for r in mine])):5.2f}: {verdict}"
        )
    worst = max((r.offline_diff_m for r in rows), default=math.nan)
    print(f"  largest |served - snapd locate| on the same samples: {worst:.1e} m; {_load()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
