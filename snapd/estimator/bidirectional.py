"""The paper's three ways to use readings A->B and B->A (section 4 and 5.B)."""

from __future__ import annotations

import numpy as np

from snapd.estimator.model import Links, Measurements, group_links


def links_for(measurements: Measurements, mode: str, *, first: int | None = None) -> Links:
    """Aggregate samples into links by the bidirectional mode.

    - "separate": one link per direction (A->B and B->A are two measurements);
    - "merge": both directions pooled into one set of samples per pair (50 + 50 -> 100);
    - "average": the mean of the two directions' means (each direction weighs the same however
      many samples it has), one link per pair.

    ``first`` keeps only the first ``first`` samples of each direction (the paper's start uses
    the average of the first five readings).
    """
    m = measurements
    tx, rx, rssi, channel = m.tx, m.rx, m.rssi, m.channel
    if first is not None:
        keep = _first_per_link(m, first)
        tx, rx, rssi = tx[keep], rx[keep], rssi[keep]
        channel = None if channel is None else channel[keep]
    n = m.n_nodes
    if mode == "separate":
        return group_links(n, tx, rx, rssi, channel=channel)
    if mode == "merge":
        return group_links(n, tx, rx, rssi, symmetric=True, channel=channel)
    if mode != "average":
        raise ValueError(f"unknown bidirectional mode {mode!r}")
    directed = group_links(n, tx, rx, rssi, channel=channel)
    pair = np.minimum(directed.tx, directed.rx).astype(np.int64) * n + np.maximum(directed.tx, directed.rx)
    uniq, inv, dirs = np.unique(pair, return_inverse=True, return_counts=True)
    mean = np.bincount(inv, weights=directed.mean) / dirs
    count = np.bincount(inv, weights=directed.count).astype(np.int64)
    # Pooled within-direction variance (the spread of the averaged reading's fast part).
    dof = directed.count - 1
    ss = np.bincount(inv, weights=directed.spread * dof)
    tot = np.bincount(inv, weights=dof)
    spread = np.where(tot > 0, ss / np.maximum(tot, 1), 0.0)
    return Links(
        n_nodes=n,
        tx=(uniq // n).astype(np.intp),
        rx=(uniq % n).astype(np.intp),
        mean=mean.astype(np.float64),
        count=count,
        spread=spread.astype(np.float64),
        symmetric=np.ones(uniq.shape[0], dtype=np.bool_),
        channels=None
        if directed.channels is None
        else np.maximum.reduceat(directed.channels[np.argsort(inv, kind="stable")], _starts(inv)).astype(
            np.int64
        ),
    )


def _starts(inv: np.ndarray) -> np.ndarray:
    """Where each group begins among the sorted group indices (every group has a member)."""
    counts = np.bincount(inv)
    starts: np.ndarray = np.r_[0, np.cumsum(counts)[:-1]]
    return starts


def _first_per_link(m: Measurements, first: int) -> np.ndarray:
    key = m.tx.astype(np.int64) * m.n_nodes + m.rx
    order = np.argsort(key, kind="stable")
    sk = key[order]
    starts = np.r_[0, np.flatnonzero(np.diff(sk)) + 1]
    rank = np.arange(sk.shape[0]) - np.repeat(starts, np.diff(np.r_[starts, sk.shape[0]]))
    keep = np.zeros(key.shape[0], dtype=bool)
    keep[order[rank < first]] = True
    return keep
