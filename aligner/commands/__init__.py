"""Subcommands of the `placematch` CLI (see placeenv/cli.py)."""
