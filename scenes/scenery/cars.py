"""Parked cars: the slots the world lays out, and the cars a condition parks in them."""
from __future__ import annotations

from typing import Any

import numpy as np

from .base import Chunk, Collector, place, templates, Site


CAR_COLORS = np.array([
    [0.75, 0.75, 0.77], [0.12, 0.12, 0.13], [0.70, 0.10, 0.10], [0.15, 0.25, 0.55], [0.92, 0.92, 0.92],
    [0.50, 0.52, 0.54], [0.20, 0.40, 0.25], [0.85, 0.70, 0.20],
])


def parking(world: Site, rng: np.random.Generator) -> None:
    """Lay out the parking slots (``world.parking``: s, lateral offset, side) along roads."""
    pc = world.conf["parking"]
    slots = []
    if float(pc["prob"]) > 0 and world.conf["road"]["kind"] == "road":
        s_lo, s_hi = world.route.extent
        slot = float(pc["slot"])
        for side in (1, -1):
            s = s_lo + rng.uniform(0, 20)
            while s < s_hi - 10:
                length = rng.uniform(*pc["stretch"])
                if rng.random() < float(pc["prob"]):
                    for a in np.arange(s, min(s + length, s_hi) - slot, slot):
                        slots.append((a + 0.5 * slot, side * (world.road_half - 1.05), side))
                s += length + rng.uniform(10, 50)
    world.parking = np.array(slots, dtype=float).reshape(-1, 3)
    if len(world.parking):
        world.parking = world.parking[np.argsort(world.parking[:, 0], kind="stable")]


def parked(world: Site, cond: dict[str, Any], seed: int) -> list[Chunk]:
    """Parked cars of a condition, chunked like the scenery.

    Which slots are taken and how far each car stands from its slot centre come
    from ``cond["dynamic_seed"]`` (keyed by the dataset ``seed``), so runs with
    the same condition park the same cars and runs with another seed do not.
    """
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xCA75, int(cond["dynamic_seed"])]))
    col = Collector(world.chunk_index, world.n_chunks)
    slots = world.parking
    n = len(slots)
    if n:
        taken = rng.random(n) < float(cond["parked_cars"])
        shift = rng.uniform(-1, 1, n) * float(cond["car_shift"])
        color = CAR_COLORS[rng.integers(len(CAR_COLORS), size=n)] * rng.uniform(0.85, 1.15, (n, 1))
        length = rng.uniform(3.8, 4.8, n)
        tall = rng.random(n) < 0.25  # vans and SUVs
        sl = slots[taken]
        s = sl[:, 0] + shift[taken]
        k = len(s)
        if k:
            pos = world.frame(s, sl[:, 1], 0.25)
            yaw = world.route.yaw(s)
            L, T = length[taken], tall[taken]
            body = place(templates()["box"], np.column_stack([L, np.full(k, 1.8), np.where(T, 1.3, 0.8)]), yaw, pos)
            col.add("car", s, body, color[taken])
            cab_z = pos + np.column_stack([np.zeros((k, 2)), np.where(T, 1.3, 0.8)])
            cab = place(templates()["box"], np.column_stack([L * np.where(T, 0.8, 0.55), np.full(k, 1.6), np.where(T, 0.55, 0.6)]), yaw, cab_z)
            col.add("car_glass", s, cab, np.tile([0.18, 0.20, 0.24], (k, 1)))
            wheels = pos + np.column_stack([np.zeros((k, 2)), np.full(k, -0.25)])
            col.add("car_glass", s, place(templates()["box"], np.column_stack([L * 0.9, np.full(k, 1.7), np.full(k, 0.3)]), yaw, wheels), np.tile([0.08, 0.08, 0.08], (k, 1)))
    return col.chunks(world._bounds, world._origins)
