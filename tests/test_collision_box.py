"""Box and cylinder distances (mjx_mppi/tasks/_distance_box.py) against C MuJoCo's mj_geomDistance
for
every pair type, separated and penetrating: the exact ones agree, the conservative ones are
never larger; where MuJoCo's capsule-box depth differs, an independent search over directions
says which is the true signed distance."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from mjx_mppi.tasks import _collision as collision
from mjx_mppi.tasks import _distance as distance

_G = mujoco.mjtGeom

# A free robot of every primitive with a closed form, offset and rotated in its body, against
# static obstacles of every type (rotated), a box on a moving body and a cylinder on a mocap body.
# The moving box and the mocap cylinder collide with nothing (MJX has no cylinder-box contact for
# them against the static obstacles); as obstacles they are still measured.
SCENE = """
<mujoco>
  <option gravity="0 0 0"/>
  <worldbody>
    <geom name="ob_plane" type="plane" size="0 0 1" pos="0 0 -0.6" euler="0.2 -0.1 0"/>
    <geom name="ob_box" type="box" size="0.3 0.2 0.15" pos="0.5 0.2 0.1" euler="0.3 0.2 0.9"/>
    <geom name="ob_cylinder" type="cylinder" size="0.25 0.2" pos="-0.4 0.3 0.2" euler="0.4 1.1 0"/>
    <geom name="ob_sphere" type="sphere" size="0.2" pos="0 -0.6 0"/>
    <geom name="ob_capsule" type="capsule" size="0.1 0.3" pos="-0.5 -0.4 0" euler="1 0 0.3"/>
    <body name="spinner" pos="0.3 -0.3 -0.2">
      <joint name="spin" type="hinge" axis="0 0 1"/>
      <geom name="ob_spin_box" type="box" size="0.05 0.4 0.1" pos="0.1 0 0" euler="0 0.3 0"
            contype="0" conaffinity="0"/>
    </body>
    <body name="target" mocap="true" pos="-0.5 -0.5 0.3">
      <geom name="ob_mocap_cylinder" type="cylinder" size="0.05 0.3" euler="1.2 0 0"
            contype="0" conaffinity="0"/>
    </body>
    <body name="robot">
      <freejoint/>
      <geom name="r_sphere" type="sphere" size="0.12" pos="0.1 -0.05 0.02"/>
      <geom name="r_capsule" type="capsule" size="0.08 0.3" pos="-0.1 0.1 0" euler="0.3 0.5 0.7"/>
      <geom name="r_box" type="box" size="0.1 0.2 0.05" pos="0 0 -0.1" euler="0.5 0 0.9"/>
      <geom name="r_cylinder" type="cylinder" size="0.1 0.15" pos="0.1 0.2 0.1" euler="0 0.7 0.2"/>
    </body>
  </worldbody>
</mujoco>
"""
COUNT = 600
NEW_TYPES = {
    frozenset(p)
    for p in [
        (_G.mjGEOM_SPHERE, _G.mjGEOM_BOX),
        (_G.mjGEOM_CAPSULE, _G.mjGEOM_BOX),
        (_G.mjGEOM_BOX, _G.mjGEOM_BOX),
        (_G.mjGEOM_PLANE, _G.mjGEOM_BOX),
        (_G.mjGEOM_SPHERE, _G.mjGEOM_CYLINDER),
        (_G.mjGEOM_CAPSULE, _G.mjGEOM_CYLINDER),
        (_G.mjGEOM_CYLINDER, _G.mjGEOM_BOX),
        (_G.mjGEOM_CYLINDER, _G.mjGEOM_CYLINDER),
        (_G.mjGEOM_PLANE, _G.mjGEOM_CYLINDER),
    ]
}
CAPSULE_BOX = frozenset((_G.mjGEOM_CAPSULE, _G.mjGEOM_BOX))


@pytest.fixture(scope="module")
def measured():
    """{unordered type pair: (ours (n,), mj_geomDistance (n,), [(geom a, geom b, pose index)])}
    over COUNT random poses, ours in float32 from one compiled program."""
    m = mujoco.MjModel.from_xml_string(SCENE)
    spec = collision.resolve_obstacles(m, "robot", [], ["ob_"])
    prepared = collision.prepare_collision_model(m, spec)
    model = mjx.put_model(
        prepared
    )  # would raise for the cylinder-box pair had it not been excluded
    rng = np.random.default_rng(11)
    qpos = np.zeros((COUNT, m.nq))
    qpos[:, :3] = rng.uniform(-0.9, 0.9, (COUNT, 3))
    quat = rng.normal(size=(COUNT, 4))
    qpos[:, 3:7] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    qpos[:, 7] = rng.uniform(-np.pi, np.pi, COUNT)
    mocap = rng.uniform(-0.8, 0.8, (COUNT, 3))
    fn = distance.make_pair_distances(prepared, spec)
    batched = jax.jit(
        jax.vmap(
            lambda q, p: fn(
                mjx.kinematics(model, mjx.make_data(model).replace(qpos=q, mocap_pos=p[None]))
            )
        )
    )
    ours = np.asarray(batched(jnp.asarray(qpos, jnp.float32), jnp.asarray(mocap, jnp.float32)))
    data = mujoco.MjData(m)
    out = {}
    for i in range(COUNT):
        data.qpos[:], data.mocap_pos[0] = qpos[i], mocap[i]
        mujoco.mj_kinematics(m, data)
        for j, (r, o) in enumerate(collision.pairs(spec)):
            kinds = frozenset((_G(m.geom_type[r]), _G(m.geom_type[o])))
            entry = out.setdefault(kinds, ([], [], []))
            entry[0].append(ours[i, j])
            entry[1].append(mujoco.mj_geomDistance(m, data, r, o, 50.0, None))
            entry[2].append((r, o, i))
    return m, qpos, mocap, {k: (np.array(a), np.array(b), c) for k, (a, b, c) in out.items()}


def test_every_box_and_cylinder_pair_type_is_measured_on_both_sides_of_contact(measured):
    _, _, _, pairs = measured
    assert NEW_TYPES <= set(pairs) and NEW_TYPES <= distance.PAIR_TYPES
    for kinds, (_, expected, _) in pairs.items():
        assert (expected < -0.02).sum() >= 10 and (expected > 0.1).sum() >= 10, kinds


def test_exact_pairs_equal_mj_geom_distance(measured):
    _, _, _, pairs = measured
    for kinds in (collision.EXACT_PAIRS & set(pairs)) - {CAPSULE_BOX}:
        got, expected, _ = pairs[kinds]
        np.testing.assert_allclose(got, expected, atol=5e-5, rtol=0, err_msg=str(kinds))
    got, expected, _ = pairs[CAPSULE_BOX]
    apart = expected >= 0
    np.testing.assert_allclose(got[apart], expected[apart], atol=5e-5, rtol=0)
    assert (got[~apart] <= expected[~apart] + 5e-5).all()  # MuJoCo's capsule-box depth is shallower


def test_conservative_pairs_are_never_larger_and_exact_when_apart(measured):
    _, _, _, pairs = measured
    assert collision.CONSERVATIVE_PAIRS <= set(pairs)
    for kinds in collision.CONSERVATIVE_PAIRS:
        got, expected, _ = pairs[kinds]
        assert (got <= expected + 1e-5).all(), kinds  # float32 rounding only
        apart, shortfall = expected > 0, expected - got
        assert np.quantile(shortfall[apart], 0.99) < 1e-5 and shortfall[apart].max() < 1e-3, kinds
        assert np.median(shortfall[~apart]) < 1e-5 and np.quantile(shortfall[~apart], 0.9) < 1e-2, (
            kinds
        )


# -- an independent reference: the signed distance of two convex solids is the largest gap between
# their projections onto a unit direction (separating axis when apart, overlap >= depth when not).


def _support(kind, size, mat, u):
    """(n,) half-widths of a centred geom along unit directions u (n, 3)."""
    local = u @ mat  # components along the geom's axes
    if kind == _G.mjGEOM_SPHERE:
        return np.full(len(u), size[0])
    if kind == _G.mjGEOM_CAPSULE:
        return size[0] + size[1] * np.abs(local[:, 2])
    if kind == _G.mjGEOM_BOX:
        return np.abs(local) @ size
    return size[0] * np.linalg.norm(local[:, :2], axis=1) + size[1] * np.abs(local[:, 2])


def _directions(n):
    """(n, 3) unit directions spread over the sphere (Fibonacci lattice)."""
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = np.pi * (1 + 5**0.5) * i
    r = np.sqrt(1 - z * z)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def _reference_distance(m, data, a, b, u):
    """max over directions u of the projection gap of geoms a and b, refined around the best."""

    def gaps(u):
        delta = data.geom_xpos[b] - data.geom_xpos[a]
        return np.abs(u @ delta) - sum(
            _support(_G(m.geom_type[g]), m.geom_size[g], data.geom_xmat[g].reshape(3, 3), u)
            for g in (a, b)
        )

    best = u[np.argmax(gaps(u))]
    for spread in (3e-2, 3e-3, 3e-4):
        local = best + spread * np.random.default_rng(0).normal(size=(4000, 3))
        local = np.vstack([best, local / np.linalg.norm(local, axis=1, keepdims=True)])
        best = local[np.argmax(gaps(local))]
    return gaps(best[None])[0]


@pytest.mark.parametrize(
    "kinds",
    [CAPSULE_BOX, frozenset((_G.mjGEOM_BOX,)), frozenset((_G.mjGEOM_CYLINDER, _G.mjGEOM_BOX))],
)
def test_penetration_depths_against_a_search_over_directions(measured, kinds):
    """Exact pairs reach the true signed distance (no direction does better, none is far off),
    including capsule-box where MuJoCo differs; the conservative cylinder-box never exceeds it."""
    m, qpos, mocap, pairs = measured
    got, expected, where = pairs[kinds]
    penetrating = np.flatnonzero(expected < 0)[:40]
    data = mujoco.MjData(m)
    u = _directions(20000)
    reference = []
    for index in penetrating:
        a, b, i = where[index]
        data.qpos[:], data.mocap_pos[0] = qpos[i], mocap[i]
        mujoco.mj_kinematics(m, data)
        reference.append(_reference_distance(m, data, a, b, u))
    reference, got = np.array(reference), got[penetrating]
    # Every direction gives a lower bound, so the reference is at most the true signed distance
    # (by its search's resolution): an exact value is never below it and never far above it.
    if kinds in collision.EXACT_PAIRS:
        assert (got >= reference - 1e-5).all() and (got <= reference + 5e-4).all()
    else:
        assert (got <= reference + 5e-4).all() and np.median(reference - got) < 1e-4
    if kinds == CAPSULE_BOX:
        assert (expected[penetrating] - reference).max() > 0.02  # MuJoCo's depth is shallower here
