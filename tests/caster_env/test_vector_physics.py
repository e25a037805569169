"""CasterWorlds: K worlds in one space step as K CasterWorlds, bit for bit."""

from __future__ import annotations

import numpy as np
import pymunk
import pytest

from caster_env import contacts
from caster_env.chipmunk import check_body_order, warm_starts
from caster_env.config import EnvConfig
from caster_env.physics import CasterWorld, CasterWorlds, WorldSpec

CONFIG = EnvConfig()
VERTICES = CONFIG.outline(None)
NOMINAL = CONFIG.nominal_for(VERTICES)


def _spec(seed: int, pivot_friction: float = 0.0) -> WorldSpec:
    rng = np.random.default_rng(seed)
    return WorldSpec(VERTICES, NOMINAL + rng.uniform(-0.03, 0.03, NOMINAL.shape),
                     CONFIG.geometry, mass=CONFIG.mass, link_mass=CONFIG.link_mass,
                     pivot_friction=pivot_friction, initial_pose=(0.1, -0.2, rng.uniform(-3, 3)),
                     initial_phi=rng.uniform(-3, 3, 4))


@pytest.mark.parametrize("pivot_friction", [0.0, 0.3])
def test_k_worlds_in_one_space_are_k_worlds_alone_through_replacements(pivot_friction):
    """Chipmunk solves each world's constraints in its own order, whatever the others: the
    states agree exactly, also after worlds were replaced (each slot's bodies and constraints
    started again as a new world's)."""
    k = 5
    singles = [CasterWorld(_spec(s, pivot_friction)) for s in range(k)]
    worlds = CasterWorlds([_spec(s, pivot_friction) for s in range(k)])
    rng, fresh = np.random.default_rng(1), 100
    for step in range(120):
        if step in (20, 50, 51, 90):
            slots = [step % k, k - 1] if step != 51 else [0]
            specs = [_spec(fresh + i, pivot_friction) for i in range(len(slots))]
            fresh += len(slots)
            for slot, spec in zip(slots, specs, strict=True):
                singles[slot] = CasterWorld(spec)
            worlds.replace(slots, specs)
        command = rng.uniform(-30, 30, (k, 4, 2))
        for world, row in zip(singles, command, strict=True):
            world.step(row, 10)
        worlds.step(command, 10)
        for i, world in enumerate(singles):
            for name in ("pose", "twist", "joint_angles", "slip", "wheel_forces",
                         "pivot_points"):
                assert np.array_equal(getattr(worlds, name)[i], getattr(world, name)), name
            for name in ("internal_force", "motor_power", "time"):
                assert getattr(worlds, name)[i] == getattr(world, name), name
    check_body_order(worlds._space, [b for parts in worlds._parts for b in parts.bodies])


def test_batched_contacts_are_their_float_twins_bit_for_bit():
    rng = np.random.default_rng(2)
    k, n = 6, 4
    links = rng.normal(size=(k, n, 6))
    command = rng.uniform(-50, 50, (k, 2 * n))
    forces = rng.normal(size=(k, 2 * n, 2)) * 20
    creep = rng.uniform(1e-4, 1e-3, (k, 2 * n))
    rows, omega = contacts.driven_ground_batch(links, command, forces, creep, 40.0, 0.025, 0.02)
    slips = contacts.slips_batch(links, omega, 0.025, 0.04)
    internal = contacts.internal_force_batch(forces)
    power = contacts.motor_power_batch(links, forces, omega, 0.025)
    for i in range(k):
        link_rows = links[i].tolist()
        pairs = [tuple(f) for f in forces[i].tolist()]
        rows_i, omega_i = contacts.driven_ground(link_rows, command[i].tolist(), pairs,
                                                 creep[i].tolist(), 40.0, 0.025, 0.02)
        assert rows[i].ravel().tolist() == rows_i and omega[i].tolist() == omega_i
        assert slips[i].ravel().tolist() == contacts.slips(link_rows, omega_i, 0.025, 0.04)
        assert internal[i] == contacts.internal_force(pairs)
        directions = contacts.contact_motion(link_rows, 0.04)[0]
        assert power[i] == contacts.motor_power(directions, pairs, omega_i, 0.025)


def test_worlds_must_match_and_be_driven():
    with pytest.raises(ValueError, match="at least one"):
        CasterWorlds([])
    three = WorldSpec(VERTICES, NOMINAL[:3], CONFIG.geometry)
    with pytest.raises(ValueError, match="same number of casters"):
        CasterWorlds([_spec(0), three])
    passive = WorldSpec(VERTICES, NOMINAL, CONFIG.geometry, passive=True)
    with pytest.raises(ValueError, match="driven"):
        CasterWorlds([passive])
    worlds = CasterWorlds([_spec(0), _spec(1)])
    with pytest.raises(ValueError, match=r"shape \(2, 4, 2\)"):
        worlds.step(np.zeros((4, 2)), 10)
    with pytest.raises(ValueError, match="finite"):
        worlds.step(np.full((2, 4, 2), np.inf), 10)
    with pytest.raises(ValueError, match="n_substeps"):
        worlds.step(None, 0)


def test_warm_starts_cover_every_constraint_of_a_world_and_clear_to_zero():
    """A replaced world starts as a new one: every constraint's accumulated impulse (pivots,
    pivot friction, wheel contacts) is read and cleared; other constraint kinds are refused."""
    worlds = CasterWorlds([_spec(0, 0.3), _spec(1, 0.3)])
    worlds.step(np.full((2, 4, 2), 20.0), 10)
    buffers = worlds._warm_starts[0]
    assert len(buffers) == len(worlds._parts[0].constraints)
    assert any(bytes(b) != bytes(len(b)) for b in buffers)  # the solver warm-starts them
    worlds.replace([0], [_spec(5, 0.3)])
    assert all(bytes(b) == bytes(len(b)) for b in buffers)
    assert any(bytes(b) != bytes(len(b)) for b in worlds._warm_starts[1])  # the other kept
    spring = pymunk.DampedSpring(pymunk.Body(1, 1), pymunk.Body(1, 1), (0, 0), (0, 0), 1, 1, 1)
    with pytest.raises(RuntimeError, match="DampedSpring"):
        warm_starts([spring])
