"""The kinds of scenery a :class:`scenes.world.World` is built from, one module per kind.

:data:`NEAR` lists the builders of the near scenery in the order the world runs them,
each with the random stream it draws from (``None``: its own stream, seeded apart so
adding it changed no other kind); they add triangles to the chunks' collector. The far
field and the ground (:data:`FAR`) come after the chunks are cut. The order is part of
the output: a builder may read what an earlier one left (buildings' footprints keep
trees, hedges and signs off them), so a new kind goes at the end of its list.
"""
from __future__ import annotations

from typing import Any, Callable, NamedTuple

from . import buildings, cars, fences, ground, hills, lamps, signs, trees, undergrowth


class Kind(NamedTuple):
    name: str
    build: Callable[..., Any]  # (world, collector, rng) for NEAR, (world, rng) for FAR
    stream: str | None  # the world's named random stream; None: its own (see the module docstring)


def _parking(world: Any, col: Any, rng: Any) -> None:
    cars.parking(world, rng)  # slots only: which are taken is the condition's (cars.parked)


#: the world's named random streams, in the order they are spawned from its seed
STREAMS = ("road", "buildings", "trees", "hedges", "lamps", "poles", "fences", "signs", "parking", "far", "ground",
           "pool")
#: seed-sequence key of the shrubs' own stream
SHRUB_STREAM_KEY = 0x5A8B

NEAR: tuple[Kind, ...] = (
    Kind("road", ground.road, "road"),
    Kind("buildings", buildings.build, "buildings"),
    Kind("fences", fences.build, "fences"),
    Kind("trees", trees.build, "trees"),
    Kind("hedges", undergrowth.hedges, "hedges"),
    Kind("shrubs", undergrowth.shrubs, None),
    Kind("lamps", lamps.lamps, "lamps"),
    Kind("poles", lamps.poles, "poles"),
    Kind("signs", signs.build, "signs"),
    Kind("parking", _parking, "parking"),
    Kind("snowbanks", ground.snowbanks, "road"),  # the road's stream, after the others (as it always was)
)
FAR: tuple[Kind, ...] = (
    Kind("far field", hills.build, "far"),
    Kind("ground", ground.ground, "ground"),
)

__all__ = ["Kind", "NEAR", "FAR", "STREAMS", "SHRUB_STREAM_KEY"]
