"""The solver's flags, shared by ``snapd locate`` and ``snapd run``: one per ``[estimator]`` setting
of ``snapd.config.LOCATE_SETTINGS``, under the same name (``--huber-k`` is ``huber_k``), with the
same values (choices and parsers come from the settings model) and the same defaults (the model's,
which are ``LocateOptions``')."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import Any, get_args

from snapd.config import LOCATE_SETTINGS, VALUE_PARSERS, EstimatorSettings

HELP = {
    "start": "the initial layout: auto (MDS or MDS-MAP refined by SMACOF, the best likelihood kept), "
    "the paper's trilateration, mds, mds-map, smacof, multi (all of them)",
    "solver": "ml (maximum likelihood on RSSI, robust, per-sensor offsets), ranges (std "
    "proportional to distance), gauss-newton (the paper's eq. 10, equal weights)",
    "bidirectional": "readings A->B and B->A: average, merge or separate (the paper's three modes)",
    "frame": "relative (sensor 1 at the origin, 2 on +x, 3 above), absolute (needs >= 3 anchors), "
    "auto (absolute when there are >= 3 anchors)",
    "offsets": "estimate per-sensor transmit/receive offsets: on, off, or auto (when the network is "
    "redundant enough and they explain the data)",
    "shadowing": "the shadowing std per link: uniform (the paper's), distance or power (a power law "
    "of the fitted distance or of the received power), auto (distance when it explains the data)",
    "calibrate": "self-calibration of the calibration's a and c with the positions (the handed "
    "calibration as a prior): on, off, or auto (when the data determine them; c only with anchors)",
    "excess_loss": "the excess-loss mixture for links blocked by walls (they only lose power): on, "
    "off, or auto (when a likelihood-ratio test says it explains the residuals)",
    "debias": "the layout's size corrected for the likelihood's own spread by a parametric bootstrap "
    "of the fit (it only shrinks; up to 100 sensors): scale, or off",
    "optima": "best (the lowest cost found) or mean (the posterior mean over the distinct optima "
    "the starts and local moves found, each weighted by its Laplace mass, mirror images aligned)",
    "blend": "with >= 3 anchors and solver ml, each sensor at the midpoint of the ml and the ranges "
    "solves (they lean opposite ways where the channel departs from the model): auto, or off",
    "huber_k": 'the Huber threshold on whitened residuals, or "none" for plain least squares',
    "offset_sigma_db": "std (dB) of the robust zero-mean prior on each sensor's offset",
    "anchor_sigma_m": "std (m) of the anchors' position priors",
    "first_readings": 'start from the mean of only the first K readings of each link (the paper: 5), or "all"',
}


def _metavar(name: str) -> str:
    return {"huber_k": "K", "first_readings": "K", "offset_sigma_db": "DB", "anchor_sigma_m": "M"}.get(
        name, name.upper()
    )


def _argparse_type(parse: Callable[[object], Any]) -> Callable[[str], Any]:
    def convert(text: str) -> Any:
        try:
            return parse(text)
        except ValueError as err:
            raise argparse.ArgumentTypeError(str(err)) from None

    convert.__name__ = parse.__name__
    return convert


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """One flag per solver setting; a flag not given leaves the setting to the configuration."""
    group = parser.add_argument_group(
        "solver", "the [estimator] settings of the same names; defaults: the configuration's, else these"
    )
    defaults = EstimatorSettings()
    for name in LOCATE_SETTINGS:
        field = EstimatorSettings.model_fields[name]
        flag = "--" + name.replace("_", "-")
        help_text = f"{HELP[name]} (default: {getattr(defaults, name)})"
        parse = VALUE_PARSERS.get(name)
        if parse is not None:
            group.add_argument(
                flag, dest=name, metavar=_metavar(name), type=_argparse_type(parse), help=help_text
            )
        else:
            group.add_argument(flag, dest=name, choices=get_args(field.annotation), help=help_text)


def overrides(args: argparse.Namespace) -> dict[str, object]:
    """The solver flags given, as dotted settings (``{"estimator.start": "mds"}``)."""
    return {
        f"estimator.{name}": getattr(args, name)
        for name in LOCATE_SETTINGS
        if getattr(args, name) is not None
    }
