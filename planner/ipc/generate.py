"""Seeded instance generators for the IPC-style domains in ``planner/ipc/domains``.

Each generator returns the text of a PDDL problem for its domain. Instances are solvable by
construction, and the same arguments (seed included) always give the same text.

    python -m planner.ipc.generate blocksworld --size 10 --seed 1 --out bw10.pddl
"""
from __future__ import annotations

import argparse
import os
import random
import sys
import tempfile
from pathlib import Path
from typing import Callable, Iterable, Sequence

DOMAINS_DIR = Path(__file__).resolve().parent / "domains"


def domain_path(name: str) -> Path:
    """The domain file of the IPC-style domain ``name`` (one of ``GENERATORS``)."""
    if name not in GENERATORS:
        raise ValueError(f"unknown IPC domain {name!r}; known: {', '.join(GENERATORS)}")
    return DOMAINS_DIR / f"{name}.pddl"


def _check(name: str, value: int, minimum: int) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")


def _problem(name: str, domain: str, objects: dict[str, Sequence[str]],
             init: Iterable[str], goal: Iterable[str]) -> str:
    """Lay out a problem: ``objects`` maps a type to its object names."""
    objs = "\n".join(f"    {' '.join(names)} - {t}" for t, names in objects.items() if names)
    init_text = "\n".join(f"    {a}" for a in init)
    goal_text = "\n".join(f"      {a}" for a in goal)
    return (f"(define (problem {name}) (:domain {domain})\n"
            f"  (:objects\n{objs})\n"
            f"  (:init\n{init_text})\n"
            f"  (:goal (and\n{goal_text})))\n")


def _towers(blocks: list[str], rng: random.Random) -> list[list[str]]:
    """Random towers (bottom first): each block, in shuffled order, starts a new tower with
    probability 1/(towers + 1), else goes on top of a random tower (about sqrt(2n) towers, like
    uniformly random states)."""
    order = blocks[:]
    rng.shuffle(order)
    towers: list[list[str]] = []
    for b in order:
        if rng.random() < 1.0 / (len(towers) + 1):
            towers.append([b])
        else:
            rng.choice(towers).append(b)
    return towers


def blocksworld(n: int, seed: int) -> str:
    """``n`` blocks in random towers; the goal is another random arrangement (its ``on`` atoms)."""
    _check("n", n, 1)
    rng = random.Random(f"blocksworld-{n}-{seed}")
    blocks = [f"b{i}" for i in range(1, n + 1)]
    init = ["(handempty)"]
    for tower in _towers(blocks, rng):
        init.append(f"(ontable {tower[0]})")
        init += [f"(on {up} {down})" for down, up in zip(tower, tower[1:])]
        init.append(f"(clear {tower[-1]})")
    goal_towers = _towers(blocks, rng)
    while n > 1 and all(len(t) == 1 for t in goal_towers):  # a goal with something to stack
        goal_towers = _towers(blocks, rng)
    goal = [f"(on {up} {down})" for t in goal_towers for down, up in zip(t, t[1:])]
    if not goal:
        goal = [f"(ontable {blocks[0]})"]
    return _problem(f"blocksworld-{n}-s{seed}", "blocksworld", {"block": blocks}, init, goal)


def gripper(n_balls: int, seed: int, n_rooms: int = 2) -> str:
    """Balls start in random rooms and must reach other random rooms; the robot starts anywhere."""
    _check("n_balls", n_balls, 1)
    _check("n_rooms", n_rooms, 2)
    rng = random.Random(f"gripper-{n_balls}-{n_rooms}-{seed}")
    rooms = [f"room{i}" for i in range(1, n_rooms + 1)]
    balls = [f"ball{i}" for i in range(1, n_balls + 1)]
    init = [f"(at-robby {rng.choice(rooms)})", "(free left)", "(free right)"]
    goal = []
    for b in balls:
        start, target = rng.sample(rooms, 2)
        init.append(f"(at {b} {start})")
        goal.append(f"(at {b} {target})")
    return _problem(f"gripper-{n_balls}-s{seed}", "gripper",
                    {"room": rooms, "ball": balls, "gripper": ["left", "right"]}, init, goal)


def logistics(n_packages: int, seed: int, n_cities: int = 0, city_size: int = 3,
              n_airplanes: int = 0) -> str:
    """Cities of ``city_size`` locations (the first an airport), one truck per city; packages
    start and end at random locations. ``n_cities`` and ``n_airplanes`` of 0 pick sizes that
    grow with ``n_packages``."""
    _check("n_packages", n_packages, 1)
    n_cities = n_cities or max(2, (n_packages + 2) // 3)
    n_airplanes = n_airplanes or max(1, n_cities // 3)
    _check("n_cities", n_cities, 1)
    _check("city_size", city_size, 1)
    _check("n_airplanes", n_airplanes, 1)
    rng = random.Random(f"logistics-{n_packages}-{n_cities}-{city_size}-{n_airplanes}-{seed}")
    cities = [f"city{c}" for c in range(1, n_cities + 1)]
    airports = [f"apt{c}" for c in range(1, n_cities + 1)]
    plain = [f"loc{c}-{k}" for c in range(1, n_cities + 1) for k in range(1, city_size)]
    trucks = [f"truck{c}" for c in range(1, n_cities + 1)]
    planes = [f"plane{a}" for a in range(1, n_airplanes + 1)]
    packages = [f"pkg{p}" for p in range(1, n_packages + 1)]
    city_locs = [[airports[c]] + [f"loc{c + 1}-{k}" for k in range(1, city_size)]
                 for c in range(n_cities)]
    init = []
    for c, locs in enumerate(city_locs):
        init += [f"(in-city {loc} {cities[c]})" for loc in locs]
        init.append(f"(at {trucks[c]} {rng.choice(locs)})")
    init += [f"(at {p} {rng.choice(airports)})" for p in planes]
    all_locs = [loc for locs in city_locs for loc in locs]
    goal = []
    for p in packages:
        start, target = rng.sample(all_locs, 2)
        init.append(f"(at {p} {start})")
        goal.append(f"(at {p} {target})")
    objects = {"city": cities, "airport": airports, "location": plain, "truck": trucks,
               "airplane": planes, "package": packages}
    return _problem(f"logistics-{n_packages}-s{seed}", "logistics", objects, init, goal)


def miconic(n_passengers: int, seed: int, n_floors: int = 0) -> str:
    """Passengers travel between two distinct random floors; ``n_floors`` of 0 means
    ``n_passengers + 2``."""
    _check("n_passengers", n_passengers, 1)
    n_floors = n_floors or n_passengers + 2
    _check("n_floors", n_floors, 2)
    rng = random.Random(f"miconic-{n_passengers}-{n_floors}-{seed}")
    floors = [f"f{i}" for i in range(n_floors)]
    people = [f"p{i}" for i in range(1, n_passengers + 1)]
    init = [f"(above {floors[i]} {floors[j]})"
            for i in range(n_floors) for j in range(i + 1, n_floors)]
    init.append(f"(lift-at {rng.choice(floors)})")
    for p in people:
        start, target = rng.sample(floors, 2)
        init += [f"(origin {p} {start})", f"(destin {p} {target})"]
    goal = [f"(served {p})" for p in people]
    return _problem(f"miconic-{n_passengers}-s{seed}", "miconic",
                    {"passenger": people, "floor": floors}, init, goal)


def rovers_lite(n_goals: int, seed: int, n_waypoints: int = 0, n_rovers: int = 0) -> str:
    """``n_goals`` goals (samples to deliver and objectives to image, about half each) over a
    random connected waypoint graph that contains the constant ``base``."""
    _check("n_goals", n_goals, 1)
    n_waypoints = n_waypoints or max(3, n_goals + 1)
    n_rovers = n_rovers or max(1, n_goals // 4)
    _check("n_waypoints", n_waypoints, 2)
    _check("n_rovers", n_rovers, 1)
    rng = random.Random(f"rovers-lite-{n_goals}-{n_waypoints}-{n_rovers}-{seed}")
    wps = ["base"] + [f"wp{i}" for i in range(1, n_waypoints)]
    edges = set()
    for i in range(1, n_waypoints):  # random spanning tree: connected by construction
        j = rng.randrange(i)
        edges.add((wps[i], wps[j]))
    for _ in range(n_waypoints // 2):  # a few shortcuts
        a, b = rng.sample(wps, 2)
        if (b, a) not in edges:
            edges.add((a, b))
    rovers = [f"rover{i}" for i in range(1, n_rovers + 1)]
    n_samples = (n_goals + 1) // 2
    samples = [f"soil{i}" for i in range(1, n_samples + 1)]
    objectives = [f"obj{i}" for i in range(1, n_goals - n_samples + 1)]
    init = [f"(path {a} {b})" for a, b in sorted(edges)] + \
           [f"(path {b} {a})" for a, b in sorted(edges)]
    init += [f"(at {r} {rng.choice(wps)})" for r in rovers]
    init += [f"(calibration-site {w})" for w in rng.sample(wps[1:], max(1, n_waypoints // 3))]
    init += [f"(sample-at {s} {rng.choice(wps[1:])})" for s in samples]
    for o in objectives:
        init += [f"(visible {o} {w})" for w in rng.sample(wps, rng.randint(1, 2))]
    goal = [f"(delivered {s})" for s in samples] + [f"(sent {o})" for o in objectives]
    objects = {"rover": rovers, "waypoint": wps[1:], "sample": samples, "objective": objectives}
    return _problem(f"rovers-lite-{n_goals}-s{seed}", "rovers-lite", objects, init, goal)


def ferry(n_cars: int, seed: int, n_locations: int = 0) -> str:
    """Cars start and end at distinct random locations; ``n_locations`` of 0 means
    ``max(3, n_cars)``."""
    _check("n_cars", n_cars, 1)
    n_locations = n_locations or max(3, n_cars)
    _check("n_locations", n_locations, 2)
    rng = random.Random(f"ferry-{n_cars}-{n_locations}-{seed}")
    locs = [f"l{i}" for i in range(1, n_locations + 1)]
    cars = [f"c{i}" for i in range(1, n_cars + 1)]
    init = [f"(at-ferry {rng.choice(locs)})", "(empty-ferry)"]
    goal = []
    for c in cars:
        start, target = rng.sample(locs, 2)
        init.append(f"(at {c} {start})")
        goal.append(f"(at {c} {target})")
    return _problem(f"ferry-{n_cars}-s{seed}", "ferry", {"car": cars, "location": locs},
                    init, goal)


#: Domain name -> generator ``f(size, seed) -> problem text``.
GENERATORS: dict[str, Callable[[int, int], str]] = {
    "blocksworld": blocksworld,
    "gripper": gripper,
    "logistics": logistics,
    "miconic": miconic,
    "rovers-lite": rovers_lite,
    "ferry": ferry,
}


def generate(name: str, size: int, seed: int) -> str:
    """The problem text of domain ``name`` at ``size`` (blocks, balls, packages, ...)."""
    if name not in GENERATORS:
        raise ValueError(f"unknown IPC domain {name!r}; known: {', '.join(GENERATORS)}")
    return GENERATORS[name](size, seed)


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same folder."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent or ".", prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def main(argv: list[str] | None = None) -> int:
    sizes = {"blocksworld": "blocks", "gripper": "balls", "logistics": "packages",
             "miconic": "passengers", "rovers-lite": "goals", "ferry": "cars"}
    parser = argparse.ArgumentParser(
        prog="python -m planner.ipc.generate",
        description="Write a seeded, solvable problem for an IPC-style domain. The domain file "
                    "is planner/ipc/domains/DOMAIN.pddl (printed with --print-domain).",
        epilog="size means: " + ", ".join(f"{d}: {s}" for d, s in sizes.items()))
    parser.add_argument("domain", choices=list(GENERATORS), help="which domain")
    parser.add_argument("--size", type=int, required=True, help="instance size (see below)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--out", type=Path, help="problem file to write (default: stdout)")
    parser.add_argument("--print-domain", action="store_true",
                        help="also print the domain file's path on stderr")
    args = parser.parse_args(argv)
    try:
        text = generate(args.domain, args.size, args.seed)
    except ValueError as e:
        parser.error(f"--size {args.size}: {e}")
    if args.out is None:
        sys.stdout.write(text)
    else:
        write_atomic(args.out, text)
    if args.print_domain:
        print(domain_path(args.domain), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
