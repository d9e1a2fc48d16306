"""Committing RSSI reports to the store: reports/s and samples/s with ``synchronous=FULL``.

One RSSI_REPORT carries up to three exchanges, six samples; the daemon commits each report in
its own transaction before the estimator sees it. The radio bounds what the store must take: a
sweep polls at most one peer every ``max(poll_interval, reply_timeout)`` (100 ms by default), so
about 10 exchanges, 20 samples, per second. Target: far above that, so that the store is never
what a round waits for. Also times a paged read-back of everything (the measurements API, export).

Run: ``python -m benchmarks.store_commit [--reports 2000] [--dir DIR]`` (DIR: the file system to
measure, by default a temporary directory)
"""

from __future__ import annotations

import argparse
import random
import tempfile
import time
from pathlib import Path

from snapd.domain import Sample
from snapd.store import Store

RADIO_SAMPLES_PER_S = 20.0


def _report(rng: random.Random, active: int, seq: int) -> list[Sample]:
    samples = []
    for peer in rng.sample([n for n in range(1, 45) if n != active], 3):
        rssi = float(rng.randrange(-95, -40))
        samples.append(Sample(tx=peer, rx=active, rssi=rssi, seq=seq, t=time.time()))
        samples.append(Sample(tx=active, rx=peer, rssi=rssi - 1.0, seq=seq, t=time.time()))
    return samples


def run(reports: int, directory: Path) -> None:
    rng = random.Random(5)
    with Store.open(directory) as store:
        r = store.create_round(polls=reports, give_up=0)
        batches = [_report(rng, 1 + k % 44, k) for k in range(reports)]
        began = time.perf_counter()
        stored = sum(len(store.add_samples(r.id, 1 + k % 44, b)) for k, b in enumerate(batches))
        took = time.perf_counter() - began
        read_began = time.perf_counter()
        read = sum(1 for _ in store.iter_samples(r.id, batch=1000))
        read_took = time.perf_counter() - read_began
    print(f"store in {directory} (synchronous=FULL, one transaction per report of 6 samples)")
    print(f"{reports} reports, {stored} samples committed in {took:.2f} s:")
    print(
        f"  {reports / took:,.0f} reports/s, {stored / took:,.0f} samples/s,"
        f" {took / reports * 1e3:.2f} ms per commit"
    )
    print(
        f"  {stored / took / RADIO_SAMPLES_PER_S:,.0f}x what one radio can produce ({RADIO_SAMPLES_PER_S:g} samples/s)"
    )
    print(f"paged read-back: {read} samples in {read_took:.3f} s ({read / read_took:,.0f} samples/s)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--reports", type=int, default=2000)
    parser.add_argument("--dir", type=Path, default=None)
    args = parser.parse_args()
    if args.dir is not None:
        run(args.reports, args.dir)
        return
    with tempfile.TemporaryDirectory(prefix="snapd-store-bench-") as tmp:
        run(args.reports, Path(tmp))


if __name__ == "__main__":
    main()
