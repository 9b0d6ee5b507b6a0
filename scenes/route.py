"""The route: a smooth open curve in the ground plane, parameterised by arc length s (m).

Everything about a place is a function of s: scenery is placed at (s, lateral offset),
frames record the s they were taken at, and the true match of a frame is the frame of
another run nearest in s.

The curve is a cubic B-spline (SciPy) through seeded control points. Its heading drifts
by a bounded random turn per control point and is kept within ``max_heading_deg`` of the
x axis, so the route never loops back on itself and scenery placed on one stretch never
overlaps another. Arc length is tabulated densely once; ``s -> spline parameter`` is a
monotone interpolation of that table.
"""
from __future__ import annotations

from typing import Any

import numpy as np
from scipy.interpolate import make_interp_spline

from .frozen import Frozen

#: defaults of a route config (see :func:`default_config`)
ROUTE_DEFAULTS: dict[str, Any] = {
    "length": 800.0,  # metres of usable route
    "control_spacing": 60.0,  # metres between spline control points
    "max_turn_deg": 25.0,  # largest heading change between control points
    "max_heading_deg": 60.0,  # heading stays within this of the x axis: no loops
    "margin": 150.0,  # route continues this far past both ends (scenery, lookahead)
}


class RouteError(ValueError):
    """A route config that cannot describe a route; the message names the field."""


def default_config() -> dict[str, Any]:
    """The route config every preset starts from."""
    return dict(ROUTE_DEFAULTS)


def _check(c: dict[str, Any]) -> None:
    """RouteError naming the first unknown key or bad value of a merged route config."""
    unknown = set(c) - set(ROUTE_DEFAULTS)
    if unknown:
        raise RouteError(f"unknown route config key(s): {sorted(unknown)}; known: {sorted(ROUTE_DEFAULTS)}")
    for key in ("length", "control_spacing"):
        if not float(c[key]) > 0:
            raise RouteError(f"route {key} must be > 0, got {c[key]!r}")
    if float(c["margin"]) < 0:
        raise RouteError(f"route margin must be >= 0, got {c['margin']!r}")
    if not 0 <= float(c["max_turn_deg"]) <= 90:
        raise RouteError(f"route max_turn_deg must be in [0, 90], got {c['max_turn_deg']!r}")



class Route:
    """A smooth open curve with arc length ``s`` in ``[0, length]``.

    The curve extends ``margin`` metres before s = 0 and after s = length so that
    scenery and the view ahead exist at both ends; positions are defined for s in
    ``[-margin, length + margin]``.
    """

    def __init__(self, conf: dict[str, Any] | None = None, seed: int = 0) -> None:
        if isinstance(conf, Frozen):  # a plan's route config: merged and checked already (scenes.plan)
            self.conf = dict(conf)
        else:
            self.conf = {**ROUTE_DEFAULTS, **(conf or {})}
            _check(self.conf)
        c = self.conf
        self.length = float(c["length"])
        self.margin = float(c["margin"])
        self.seed = int(seed)

        rng = np.random.default_rng(np.random.SeedSequence([self.seed, 0x5EED0]))
        total = self.length + 2 * self.margin
        spacing = float(c["control_spacing"])
        n = int(np.ceil(total * 1.2 / spacing)) + 4  # spline is longer than the chord: oversample
        max_turn = np.radians(float(c["max_turn_deg"]))
        max_head = np.radians(float(c["max_heading_deg"]))
        heading = np.empty(n)
        h = rng.uniform(-0.3, 0.3) * max_head
        for i in range(n):  # a short loop over control points, not over frames
            heading[i] = h
            h = float(np.clip(h + rng.uniform(-max_turn, max_turn), -max_head, max_head))
        steps = spacing * np.stack([np.cos(heading), np.sin(heading)], axis=1)
        ctrl = np.vstack([[0.0, 0.0], np.cumsum(steps, axis=0)])
        self.control_points = ctrl

        u = np.arange(len(ctrl), dtype=float)
        self._spline = make_interp_spline(u, ctrl, k=3, bc_type="natural")
        self._dspline = self._spline.derivative()
        # dense arc-length table: 0.25 m resolution is far below any placement tolerance
        uu = np.linspace(0, u[-1], int(np.ceil(u[-1] * spacing * 1.5 / 0.25)) + 1)
        speed = np.linalg.norm(self._dspline(uu), axis=1)
        arc = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(uu))])
        if arc[-1] < total:
            raise RouteError("route construction fell short; increase control_spacing")  # pragma: no cover
        # s = 0 sits `margin` metres into the curve
        self._uu = uu
        self._arc = arc - self.margin

    # -- geometry -------------------------------------------------------------
    def _u(self, s: np.ndarray) -> np.ndarray:
        return np.interp(s, self._arc, self._uu)

    def position(self, s: float | np.ndarray) -> np.ndarray:
        """``(..., 2)`` ground-plane position of the route centre at arc length s."""
        s = np.asarray(s, dtype=float)
        return self._spline(self._u(s))

    def tangent(self, s: float | np.ndarray) -> np.ndarray:
        """``(..., 2)`` unit tangent (direction of travel) at s."""
        d = self._dspline(self._u(np.asarray(s, dtype=float)))
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def normal(self, s: float | np.ndarray) -> np.ndarray:
        """``(..., 2)`` unit normal pointing to the left of the direction of travel."""
        t = self.tangent(s)
        return np.stack([-t[..., 1], t[..., 0]], axis=-1)

    def yaw(self, s: float | np.ndarray) -> np.ndarray:
        """Heading (radians, counter-clockwise from +x) of the direction of travel at s."""
        t = self.tangent(s)
        return np.arctan2(t[..., 1], t[..., 0])

    def offset_position(self, s: float | np.ndarray, lateral: float | np.ndarray) -> np.ndarray:
        """Position ``lateral`` metres to the left (negative: right) of the centre at s."""
        lateral = np.asarray(lateral, dtype=float)
        return self.position(s) + lateral[..., None] * self.normal(s)

    def curvature(self, s: float | np.ndarray) -> np.ndarray:
        """Signed curvature (1/m) at s, from a central difference of the heading."""
        s = np.asarray(s, dtype=float)
        h = 0.5
        dyaw = np.angle(np.exp(1j * (self.yaw(s + h) - self.yaw(s - h))))
        return dyaw / (2 * h)

    @property
    def extent(self) -> tuple[float, float]:
        """The s range on which the curve is defined, margins included."""
        return (-self.margin, self.length + self.margin)

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly record of what determines this route."""
        return {"seed": self.seed, **self.conf}
