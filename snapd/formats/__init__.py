"""snapd's file formats (docs/formats.md): measurements CSV, positions CSV, calibration TOML, and
the packaged environment profiles. Readers raise ``InputFileError`` naming the file, the line and
the field; writers take plain domain values. No numpy here: this is the edge where text becomes
typed values."""

from snapd.formats.calibration import (
    LEVEL_MAX,
    NODE_ID_MAX,
    OFFSET_MAX,
    SCALE_MAX,
    SLOPE_MAX,
    SPREAD_MAX,
    calibration_from_dict,
    calibration_problems,
    calibration_to_dict,
    calibration_to_toml,
    check_calibration,
    default_model_note,
    parse_calibration_toml,
    read_calibration_toml,
    write_calibration_toml,
)
from snapd.formats.estimate import Stage, flag_reason, from_estimate
from snapd.formats.measurement_columns import read_measurement_columns
from snapd.formats.measurements import (
    MEASUREMENT_COLUMNS,
    RSSI_KINDS,
    read_measurements_csv,
    write_measurements_csv,
)
from snapd.formats.positions import (
    PositionRow,
    anchor_problem,
    positions_from_dict,
    positions_from_json,
    positions_rows,
    positions_to_dict,
    positions_to_json,
    read_anchors_csv,
    read_positions_csv,
    read_positions_rows,
    write_positions_csv,
)
from snapd.formats.profiles import Profile, list_profiles, load_profile

__all__ = [
    "LEVEL_MAX",
    "MEASUREMENT_COLUMNS",
    "NODE_ID_MAX",
    "OFFSET_MAX",
    "RSSI_KINDS",
    "SCALE_MAX",
    "SLOPE_MAX",
    "SPREAD_MAX",
    "PositionRow",
    "Profile",
    "Stage",
    "anchor_problem",
    "calibration_from_dict",
    "calibration_problems",
    "calibration_to_dict",
    "calibration_to_toml",
    "check_calibration",
    "default_model_note",
    "flag_reason",
    "from_estimate",
    "list_profiles",
    "load_profile",
    "parse_calibration_toml",
    "positions_from_dict",
    "positions_from_json",
    "positions_rows",
    "positions_to_dict",
    "positions_to_json",
    "read_anchors_csv",
    "read_calibration_toml",
    "read_measurement_columns",
    "read_measurements_csv",
    "read_positions_csv",
    "read_positions_rows",
    "write_calibration_toml",
    "write_measurements_csv",
    "write_positions_csv",
]
