#!/usr/bin/env python
"""Thin front end of the main job: same as `placematch demo` (see placeenv/demo.py)."""
import sys

from placeenv.cli import main

if __name__ == "__main__":
    sys.exit(main(["demo", *sys.argv[1:]]))
