"""The daemon: the composition root (``core``), its process life (``runner``), what it starts from
(``inputs``), the round scheduler (``scheduler``), the estimator worker process (``worker``), the
event hub (``events``), metrics and sd_notify (``systemd``)."""

from snapd.daemon.inputs import DEFAULT_SIM_URL
from snapd.daemon.runner import run_daemon

__all__ = ["DEFAULT_SIM_URL", "run_daemon"]
