"""The simulated sensor network: snapd's embedded default and its test bed (docs/simulator.md).

The mote side of docs/protocol.md (a relay and N sensors) behind a real pseudo-terminal or a TCP
port, over a physically modelled radio; scenarios are TOML files in ``snapd/data/scenarios``."""

from snapd.sim.embedded import (
    EmbeddedSimulator,
    SimUrl,
    TcpSimulator,
    parse_sim_url,
    resolve_scenario,
    serve_tcp,
)
from snapd.sim.offline import calibration_session, field_samples, round_samples
from snapd.sim.scenario import NodeSpec, Scenario, builtin_scenarios, load_scenario

__all__ = [
    "EmbeddedSimulator",
    "NodeSpec",
    "Scenario",
    "SimUrl",
    "TcpSimulator",
    "builtin_scenarios",
    "calibration_session",
    "field_samples",
    "load_scenario",
    "parse_sim_url",
    "resolve_scenario",
    "round_samples",
    "serve_tcp",
]
