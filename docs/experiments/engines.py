"""Is another installable 2-D engine faster than Chipmunk on a bed like ours? Box2D 2.3.

Usage (Box2D is not a gmvh dependency: use a scratch environment):
    python -m venv /tmp/b2 && /tmp/b2/bin/pip install box2d==2.3.10 pymunk numpy
    /tmp/b2/bin/python docs/experiments/engines.py pymunk
    /tmp/b2/bin/python docs/experiments/engines.py box2d

One core. The same 3,000 disks (radius 1.5 mm +-10%, friction 0.35, in a 330 mm wide box; mm,
g = 9810 mm/s^2) are dropped from a grid, settled for 1.2 s at dt 1 ms, then 300 steps of
2.5 ms are timed (CPU ms per step): pymunk with gmvh's settings for disks (30 iterations, the
spatial hash and slop of `gmvh_core/sim/bed.py`), Box2D with 30 velocity + 3 position
iterations and with its default 8 + 3. No probe: it compares the engines' step on a resting
pile, not their accuracy.
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np

N_X, N_Y, R, W = 100, 30, 1.5, 330.0
G, MU = 9810.0, 0.35
rng = np.random.default_rng(0)
RADII = R * (1 + 0.1 * rng.uniform(-1, 1, N_X * N_Y))
XS = [(i + 0.5) * W / N_X + rng.uniform(-0.2, 0.2) for j in range(N_Y) for i in range(N_X)]
YS = [3 + j * 3.3 * R for j in range(N_Y) for i in range(N_X)]
WALLS = (((0.0, 0.0), (W, 0.0)), ((0.0, 0.0), (0.0, 400.0)), ((W, 0.0), (W, 400.0)))


def pymunk_ms(iterations: int, dt: float, settle: int = 1200, steps: int = 300) -> float:
    import pymunk

    space = pymunk.Space()
    space.use_spatial_hash(4.4 * R * 1.1, 4 * len(XS) + 64)
    space.gravity = (0.0, -G)
    space.iterations = iterations
    space.collision_slop = 0.005 * R
    space.collision_bias = (1 - 0.3) ** 60
    for a, b in WALLS:
        wall = pymunk.Segment(space.static_body, a, b, 1.0)
        wall.friction = MU
        space.add(wall)
    for x, y, r in zip(XS, YS, RADII, strict=True):
        body = pymunk.Body()
        body.position = (x, y)
        disk = pymunk.Circle(body, r)
        disk.density, disk.friction = 1e-6, MU
        space.add(body, disk)
    for _ in range(settle):
        space.step(0.001)
    t0 = time.process_time()
    for _ in range(steps):
        space.step(dt)
    return (time.process_time() - t0) / steps * 1e3


def box2d_ms(vel: int, pos: int, dt: float, settle: int = 1200, steps: int = 300) -> float:
    import Box2D

    world = Box2D.b2World(gravity=(0.0, -G), doSleep=False)
    ground = world.CreateStaticBody()
    for a, b in WALLS:
        ground.CreateEdgeFixture(vertices=[a, b], friction=MU)
    for x, y, r in zip(XS, YS, RADII, strict=True):
        body = world.CreateDynamicBody(position=(x, y))
        body.CreateCircleFixture(radius=r, density=1e-6, friction=MU)
    for _ in range(settle):
        world.Step(0.001, 10, 3)
    t0 = time.process_time()
    for _ in range(steps):
        world.Step(dt, vel, pos)
    return (time.process_time() - t0) / steps * 1e3


if __name__ == "__main__":
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    if sys.argv[1:] == ["pymunk"]:
        print(f"pymunk, 30 iterations, dt 2.5 ms: {pymunk_ms(30, 0.0025):.2f} ms/step")
    elif sys.argv[1:] == ["box2d"]:
        print(f"box2d, 30 + 3 iterations, dt 2.5 ms: {box2d_ms(30, 3, 0.0025):.2f} ms/step")
        print(f"box2d, 8 + 3 iterations, dt 2.5 ms: {box2d_ms(8, 3, 0.0025):.2f} ms/step")
    else:
        sys.exit(__doc__)
