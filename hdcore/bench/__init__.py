"""Benchmarks that ship with the package (``hdconv bench``): they measure, ``hdcore.cli.bench`` prints."""
