"""The package version, read by the build (pyproject.toml) and by every output that records it."""

VERSION = "0.1.0"
