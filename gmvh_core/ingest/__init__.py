"""Ingest of real recordings: `gmvh ingest`, and the force-CSV readers others use."""

from gmvh_core.ingest.command import register
from gmvh_core.ingest.core import IngestConfig, ingest
from gmvh_core.ingest.forcecsv import (
    ColumnMapping,
    WideDrag,
    parse_columns_csv,
    parse_wide_csv,
    read_columns_csv,
    read_wide_csv,
)
from gmvh_core.ingest.phase import PhaseRule, detect_phase, resample_force

__all__ = [
    "ColumnMapping",
    "IngestConfig",
    "PhaseRule",
    "WideDrag",
    "detect_phase",
    "ingest",
    "parse_columns_csv",
    "parse_wide_csv",
    "read_columns_csv",
    "read_wide_csv",
    "register",
    "resample_force",
]
