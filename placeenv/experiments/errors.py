"""The experiments' one error type and the digest their cache keys use."""
from __future__ import annotations

import hashlib
import json
from typing import Any


class ExperimentError(ValueError):
    """A bad experiment configuration or input; the message names it."""


def _digest(data: Any, n: int = 12) -> str:
    blob = json.dumps(data, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:n]
