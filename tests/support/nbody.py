"""A yardstick for one CPU core's speed at plain CPython: the classic five-body n-body
simulation (the Sun and the four gas giants, leapfrog steps of 0.01 days), as published
Raspberry Pi 4 timings use it (5,000,000 steps in 158 s on a Pi 4 Model B at 1.5 GHz,
performance governor: chaitanyamehta.github.io, "Performance Analysis of Languages on
Raspberry Pi"). Written here from the algorithm; prints the energy before and after
(-0.169075164 and -0.169083134 for 5e6 steps) and the seconds the steps took.

    .venv/bin/python tests/support/nbody.py 5000000
"""

from __future__ import annotations

import math
import sys
import time

DAYS_PER_YEAR = 365.24
SOLAR_MASS = 4 * math.pi * math.pi

# x, y, z (AU), vx, vy, vz (AU/day), mass (solar masses); the classic initial state.
BODIES = [
    [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
    [4.84143144246472090e00, -1.16032004402742839e00, -1.03622044471123109e-01,
     1.66007664274403694e-03, 7.69901118419740425e-03, -6.90460016972063023e-05,
     9.54791938424326609e-04],
    [8.34336671824457987e00, 4.12479856412430479e00, -4.03523417114321381e-01,
     -2.76742510726862411e-03, 4.99852801234917238e-03, 2.30417297573763929e-05,
     2.85885980666130812e-04],
    [1.28943695621391310e01, -1.51111514016986312e01, -2.23307578892655734e-01,
     2.96460137564761618e-03, 2.37847173959480950e-03, -2.96589568540237556e-05,
     4.36624404335156298e-05],
    [1.53796971148509165e01, -2.59193146099879641e01, 1.79258772950371181e-01,
     2.68067772490389322e-03, 1.62824170038242295e-03, -9.51592254519715870e-05,
     5.15138902046611451e-05],
]  # fmt: skip


def _state() -> list[list[float]]:
    bodies = [list(b) for b in BODIES]
    for b in bodies[1:]:
        b[3], b[4], b[5] = (v * DAYS_PER_YEAR for v in b[3:6])
        b[6] *= SOLAR_MASS
    bodies[0][6] = SOLAR_MASS
    px = sum(b[3] * b[6] for b in bodies)
    py = sum(b[4] * b[6] for b in bodies)
    pz = sum(b[5] * b[6] for b in bodies)
    bodies[0][3], bodies[0][4], bodies[0][5] = (-p / SOLAR_MASS for p in (px, py, pz))
    return bodies


def energy(bodies: list[list[float]]) -> float:
    e = 0.0
    for i, a in enumerate(bodies):
        e += 0.5 * a[6] * (a[3] * a[3] + a[4] * a[4] + a[5] * a[5])
        for b in bodies[i + 1 :]:
            dx, dy, dz = a[0] - b[0], a[1] - b[1], a[2] - b[2]
            e -= a[6] * b[6] / math.sqrt(dx * dx + dy * dy + dz * dz)
    return e


def advance(bodies: list[list[float]], steps: int, dt: float = 0.01) -> None:
    pairs = [(bodies[i], bodies[j]) for i in range(5) for j in range(i + 1, 5)]
    for _ in range(steps):
        for a, b in pairs:
            dx, dy, dz = a[0] - b[0], a[1] - b[1], a[2] - b[2]
            mag = dt / (dx * dx + dy * dy + dz * dz) ** 1.5
            ma, mb = a[6] * mag, b[6] * mag
            a[3] -= dx * mb
            a[4] -= dy * mb
            a[5] -= dz * mb
            b[3] += dx * ma
            b[4] += dy * ma
            b[5] += dz * ma
        for body in bodies:
            body[0] += dt * body[3]
            body[1] += dt * body[4]
            body[2] += dt * body[5]


def main() -> int:
    steps = int(sys.argv[1]) if len(sys.argv) > 1 else 5_000_000
    bodies = _state()
    print(f"{energy(bodies):.9f}")
    t0 = time.perf_counter()
    advance(bodies, steps)
    dt = time.perf_counter() - t0
    print(f"{energy(bodies):.9f}")
    print(f"{steps} steps in {dt:.1f} s (a Pi 4 core, published: 158 s for 5e6)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
