"""SQLite storage of rounds, samples, nodes, positions, calibration and anchors.

``Store`` is the synchronous database (one connection); ``AsyncStore`` runs it on a worker thread
for the event loop. See ``database.py`` for the guarantees."""

from snapd.store.aio import AsyncStore
from snapd.store.database import DB_NAME, RESTARTED, Store, StoreError, wire_id

__all__ = ["DB_NAME", "RESTARTED", "AsyncStore", "Store", "StoreError", "wire_id"]
