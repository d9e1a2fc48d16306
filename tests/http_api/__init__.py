"""Tests of snapd.http (not named tests/http: pytest would import it as a top-level ``http`` package,
shadowing the standard library's)."""
