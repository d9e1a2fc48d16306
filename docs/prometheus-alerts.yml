# Sample Prometheus alerting rules for snapd (docs/metrics.md lists every metric). Load it from
# prometheus.yml with `rule_files: [/etc/prometheus/snapd-alerts.yml]`; the scrape job is assumed
# to be named "snapd" (`- job_name: snapd` with `static_configs: [{targets: ["127.0.0.1:8080"]}]`).
# tests/e2e/test_prometheus.py checks it with `promtool check rules` and that every metric it
# names is one a running daemon exposes.
groups:
  - name: snapd
    rules:
      - alert: SnapdDown
        expr: up{job="snapd"} == 0
        for: 2m
        labels:
          severity: critical
        annotations:
          summary: "snapd on {{ $labels.instance }} does not answer /metrics"
          description: "Prometheus could not scrape snapd for 2 minutes: the daemon is down or its HTTP API is unreachable."

      - alert: SnapdRelayLinkDown
        expr: snapd_link_up == 0
        for: 2m
        labels:
          severity: critical
        annotations:
          summary: "snapd on {{ $labels.instance }} has lost the relay mote"
          description: "The serial link to the relay has been down for 2 minutes (cable pulled, adapter gone, ser2net down). snapd reconnects by itself; rounds wait for it and fail as link_lost after round.link_wait_s."

      - alert: SnapdSerialLineCorrupt
        expr: sum by (instance) (rate(snapd_link_frames_dropped_total[10m])) > 0.05 * sum by (instance) (rate(snapd_link_frames_received_total[10m]))
        for: 10m
        labels:
          severity: warning
        annotations:
          summary: "snapd on {{ $labels.instance }} drops more than 5 % of the relay's frames"
          description: "Frames fail their CRC or are malformed (see snapd_link_frames_dropped_total by reason): a wrong baud rate, a noisy cable, or a relay firmware bug."

      - alert: SnapdRoundsFailing
        expr: increase(snapd_rounds_ended_total{state="failed"}[1h]) >= 3
        labels:
          severity: warning
        annotations:
          summary: "snapd on {{ $labels.instance }}: 3 or more rounds failed in the last hour"
          description: "GET /api/v1/rounds shows each round's reason (too_few_sensors, link_lost, solve_failed, restarted)."

      - alert: SnapdSensorsMissing
        expr: snapd_sensors < 3
        for: 15m
        labels:
          severity: warning
        annotations:
          summary: "snapd on {{ $labels.instance }} knows fewer than 3 sensors"
          description: "A round needs at least three sensors; check their batteries (GET /api/v1/nodes shows battery_mv) and radio range."

      - alert: SnapdSolveSlow
        expr: histogram_quantile(0.9, sum by (instance, le) (rate(snapd_estimator_solve_duration_seconds_bucket[1h]))) > 60
        for: 1h
        labels:
          severity: info
        annotations:
          summary: "snapd on {{ $labels.instance }}: batch solves take over a minute"
          description: "The 90th percentile of the end-of-round batch solve is above 60 s: positions are final late. A network of thousands of sensors takes tens of seconds; more means an overloaded machine."

      - alert: SnapdInternalErrors
        expr: increase(snapd_http_internal_errors_total[15m]) > 0 or increase(snapd_estimator_failures_total[15m]) > 0
        labels:
          severity: warning
        annotations:
          summary: "snapd on {{ $labels.instance }} met a bug"
          description: "An API request answered 500, or an estimator update or solve failed; the journal (journalctl -u wsn-snapd) has the traceback. Please report it."
