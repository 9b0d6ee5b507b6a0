"""Generate a dataset from a named preset (a thin front end to `placematch generate`).

    python scripts/generate.py PRESET --out DIR [--seed N] [--frames N] [--size WxH]
                               [--length M] [--workers N] [--set JSON]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from scenes.commands import generate  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="generate.py", description=generate.__doc__.splitlines()[0])
    generate.add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return generate.run(args)
    except (ValueError, OSError) as e:
        parser.exit(2, f"generate.py: error: {e}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
