"""Test doubles built on snapd's real frame and message code (usable by any test)."""
