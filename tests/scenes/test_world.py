"""The world: seeded scenery, the repetitiveness knob, parked cars per condition, budget."""
from __future__ import annotations

import numpy as np
import pytest

from scenes.conditions import resolve_condition
from scenes.route import Route
from scenes.world import World, WorldError, paint


@pytest.fixture(scope="module")
def route() -> Route:
    return Route({"length": 400.0}, seed=2)


def _footprints(world: World) -> np.ndarray:
    """(length, depth) of every building."""
    return np.array([(b - a, l1 - l0) for side in (1, -1) for a, b, l0, l1 in world._occupied[side]])


def test_same_seed_same_world_other_seed_other_world(route: Route) -> None:
    a, b = World(route, {}, seed=1), World(route, {}, seed=1)
    c = World(route, {}, seed=2)
    assert [sorted(ch.parts) for ch in a.chunks] == [sorted(ch.parts) for ch in b.chunks]
    assert all(np.array_equal(pa.tris, pb.tris) and np.array_equal(pa.color, pb.color)
               for ca, cb in zip(a.chunks, b.chunks) for pa, pb in zip(ca.parts.values(), cb.parts.values()))
    assert not np.array_equal(_footprints(a), _footprints(c))


def test_layout_does_not_repeat_unless_asked(route: Route) -> None:
    varied = _footprints(World(route, {}, seed=3))
    assert len(varied) > 20 and len(np.unique(varied.round(3), axis=0)) == len(varied)
    pooled = _footprints(World(route, {"repetitiveness": 1.0, "template_pool": 2}, seed=3))
    assert len(np.unique(pooled.round(3), axis=0)) <= 2  # every building from a pool of two designs
    half = _footprints(World(route, {"repetitiveness": 0.5, "template_pool": 2}, seed=3))
    n_unique = len(np.unique(half.round(3), axis=0))
    assert 2 < n_unique < len(half)


def test_parked_cars_move_with_the_dynamic_seed(route: Route) -> None:
    world = World(route, {}, seed=4)
    assert len(world.parking) > 10

    def cars(**kw):
        cond = resolve_condition({"preset": "day", **kw})
        return np.concatenate([c.parts["car"].tris.reshape(-1, 9) + np.tile(c.origin, 3)
                               for c in world.cars(cond, seed=4) if "car" in c.parts])

    a, b, c = cars(dynamic_seed=1), cars(dynamic_seed=1), cars(dynamic_seed=2)
    assert np.array_equal(a, b)
    assert a.shape != c.shape or not np.allclose(a, c)
    assert not any("car" in ch.parts for ch in world.cars(resolve_condition({"preset": "day", "parked_cars": 0.0}), 4))


def test_seasons_paint_foliage_and_snow(route: Route) -> None:
    world = World(route, {"trees": {"density": 0.3}}, seed=5)
    chunk = max(world.chunks, key=lambda c: len(c.parts.get("canopy", c.parts["road"]).tris))
    summer = paint(chunk.parts, resolve_condition("summer"))["lit"]
    winter = paint(chunk.parts, resolve_condition("winter"))["lit"]
    assert len(winter[0]) < len(summer[0])  # canopies and undergrowth gone
    assert winter[1].mean() > summer[1].mean() + 0.1  # snow on everything facing up
    night = paint(chunk.parts, resolve_condition("night"))
    assert "emissive" in night and "emissive" not in paint(chunk.parts, resolve_condition("day"))


def test_triangle_budget_is_modest() -> None:
    route = Route({"length": 1200.0}, seed=0)
    world = World(route, {}, seed=0)
    near = max(sum(world.chunks[i].triangle_count() for i in world.chunks_near(s)) for s in np.arange(0, 1200, 50))
    assert near < 60_000  # what one frame draws of the near scenery


def test_bad_world_config_is_named(route: Route) -> None:
    with pytest.raises(WorldError, match="trees.densty"):
        World(route, {"trees": {"densty": 1}}, seed=0)
    with pytest.raises(WorldError, match="repetitiveness"):
        World(route, {"repetitiveness": 2.0}, seed=0)
