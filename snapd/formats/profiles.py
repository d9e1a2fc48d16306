"""Environment profiles: packaged calibrations for when no calibration is possible (the paper's
"open countryside" case).

Each profile is a calibration TOML in ``snapd/data/environments/`` (``config/environments`` links
to it) with an extra ``[profile]`` table (name, description, source); the file's comments say where
its values come from. Any profile file is also a valid ``--calibration`` file.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from importlib import resources

from snapd.errors import UsageError
from snapd.estimator import Calibration
from snapd.formats.calibration import parse_calibration_toml

_PACKAGE_DIR = "data/environments"


@dataclass(frozen=True, slots=True)
class Profile:
    """One environment profile: its name, one line of description, its source, its calibration."""

    name: str
    description: str
    source: str
    calibration: Calibration
    text: str  # the file's full text, comments included


def _parse(name: str, text: str) -> Profile:
    where = f"environment profile {name!r}"
    cal = parse_calibration_toml(text, where)
    meta = tomllib.loads(text).get("profile", {})
    return Profile(
        name=str(meta.get("name", name)),
        description=str(meta.get("description", "")),
        source=str(meta.get("source", "")),
        calibration=cal,
        text=text,
    )


def list_profiles() -> list[Profile]:
    """Every packaged profile, sorted by name."""
    folder = resources.files("snapd").joinpath(_PACKAGE_DIR)
    out = [
        _parse(entry.name.removesuffix(".toml"), entry.read_text(encoding="utf-8"))
        for entry in folder.iterdir()
        if entry.name.endswith(".toml")
    ]
    return sorted(out, key=lambda p: p.name)


def load_profile(name: str) -> Profile:
    """The profile of that name; UsageError listing the known names when there is none."""
    profiles = {p.name: p for p in list_profiles()}
    if name not in profiles:
        known = ", ".join(sorted(profiles))
        raise UsageError(f"no environment profile {name!r} (known: {known})")
    return profiles[name]
