"""Reliability and security, measured (issue 7): faults, bad input and load against the real daemon.

``python -m benchmarks.reliability`` runs the long suite and prints the table that
docs/reliability.md records; ``--quick`` runs the small version that tests/reliability also runs
in CI. Every server binds 127.0.0.1; every loop is bounded in count and time; the only processes
signalled are the ``snapd run`` children started here, by their pid.
"""
