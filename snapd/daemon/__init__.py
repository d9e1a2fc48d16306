"""The daemon: the composition root (core), its process life (runner), what it starts from (inputs), the round scheduler, the estimator worker process, the event hub, metrics and sd_notify."""
