"""Robot-obstacle distances from MJX: exact against the analytic sphere-capsule distance, no
false "feasible", the pre-step/final-state convention, pair selection, and input errors."""

import math
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from mjx_mppi import TaskError
from mjx_mppi.tasks import _collision as collision
from mjx_mppi.tasks import _distance as distance

SCENE = Path(__file__).resolve().parent.parent / "models" / "dubins_car.xml"
N, T = 64, 20
W_MAX = 1.5 * math.pi


@pytest.fixture(scope="module")
def scene():
    mj_model = mujoco.MjModel.from_xml_path(str(SCENE))
    spec = collision.resolve_obstacles(mj_model, "car", [], ["pillar_"])
    return mj_model, spec, collision.prepare_collision_model(mj_model, spec)


@pytest.fixture(scope="module")
def rollouts(scene):
    """Random rollouts through the clutter, many of whose states penetrate pillars.

    Half start anywhere in the arena with yaw rates over the whole bound; the other half are
    aimed (by running the Dubins recursion backwards) to end inside a pillar, so that the final
    pass sees penetrations too. Returns qpos (N, T+1, 3); min_distance (N, T+1) for states
    0..T (0..T-1 read after each mjx.step, T from the final kinematics pass); pair distances
    (N, T, num_pairs) as read after each mjx.step.
    """
    mj_model, spec, prepared = scene
    model = mjx.put_model(prepared)
    pair_distances = distance.make_pair_distances(prepared, spec)
    min_distance = distance.make_min_distance(prepared, spec)
    rng = np.random.default_rng(1)
    half = N // 2
    qpos0 = np.column_stack(
        [rng.uniform(-1.5, 6.5, N), rng.uniform(-1.0, 7.0, N), rng.uniform(-np.pi, np.pi, N)]
    )
    yaw_rates = np.concatenate(
        [rng.uniform(-W_MAX, W_MAX, (half, T)), rng.uniform(-1.0, 1.0, (N - half, T))]
    )
    for j in range(half, N):
        pillar = spec.obstacle_geoms[j % len(spec.obstacle_geoms)]
        x = (
            mj_model.geom_pos[pillar, :2]
            + rng.uniform(-0.5, 0.5, 2) * mj_model.geom_size[pillar, 0]
        )
        heading = rng.uniform(-np.pi, np.pi)
        for w in yaw_rates[j, ::-1]:
            heading -= w * 0.1
            x = x - 0.4 * np.array([np.cos(heading), np.sin(heading)])
        qpos0[j] = [x[0], x[1], heading]

    def rollout(q0, ws):
        def step(data, w):
            data = mjx.step(model, data.replace(ctrl=jnp.stack([4.0, 0.0, w])))
            return data, (data.qpos, min_distance(data), pair_distances(data))

        data0 = mjx.make_data(model).replace(qpos=q0)
        final, (qpos, dist, pair_dist) = jax.lax.scan(step, data0, ws)
        last = min_distance(mjx.kinematics(model, final))
        return qpos, jnp.append(dist, last), pair_dist

    qpos, dist, pair_dist = map(
        np.asarray,
        jax.jit(jax.vmap(rollout))(
            jnp.asarray(qpos0, jnp.float32), jnp.asarray(yaw_rates, jnp.float32)
        ),
    )
    return np.concatenate([qpos0[:, None], qpos], axis=1), dist, pair_dist


def analytic_distances(mj_model, spec, qpos):
    """(..., num_obstacles) planar sphere-capsule distances |p - c| - r_capsule - r_sphere, float64.

    Exact here because every pillar is a vertical capsule whose segment spans the car's height.
    """
    car_radius = mj_model.geom_size[spec.robot_geoms[0], 0]
    centres = mj_model.geom_pos[list(spec.obstacle_geoms), :2]
    radii = mj_model.geom_size[list(spec.obstacle_geoms), 0]
    return np.linalg.norm(qpos[..., None, :2] - centres, axis=-1) - radii - car_radius


def test_pairs_are_exactly_robot_times_obstacle(scene, rollouts):
    mj_model, spec, _ = scene
    _, _, pair_dist = rollouts
    assert collision.pairs(spec) == [(spec.robot_geoms[0], g) for g in spec.obstacle_geoms]
    assert pair_dist.shape == (N, T, len(spec.obstacle_geoms))
    assert all(mj_model.geom(g).name.startswith("pillar_") for g in spec.obstacle_geoms)


def test_every_pair_distance_is_exact_even_far_past_the_margin(scene, rollouts):
    mj_model, spec, _ = scene
    qpos, _, pair_dist = rollouts
    expected = analytic_distances(mj_model, spec, qpos[:, :T])  # read after step t: state t
    np.testing.assert_allclose(pair_dist, expected, atol=1e-4, rtol=0)
    assert expected.max() > 5.0  # margin is 0, yet pairs metres apart get their true distance


def test_min_distance_matches_analytic_and_never_reports_a_penetration_feasible(scene, rollouts):
    mj_model, spec, _ = scene
    qpos, dist, _ = rollouts
    exact = analytic_distances(mj_model, spec, qpos).min(axis=-1)  # (N, T+1)
    np.testing.assert_allclose(dist, exact, atol=1e-4, rtol=0)
    penetrating = exact < 0
    assert penetrating.sum() > 100 and penetrating[:, T].sum() > 20  # the final pass is exercised
    assert (dist[penetrating] < 0).all()


def test_poses_after_a_step_describe_the_state_before_it(scene, rollouts):
    mj_model, spec, _ = scene
    qpos, dist, _ = rollouts
    after = analytic_distances(mj_model, spec, qpos[:, 1:]).min(axis=-1)
    assert np.abs(dist[:, :T] - after).max() > 0.1  # the state after the step is 0.4 m away


def test_prepare_switches_contacts_off_and_keeps_the_original_model(scene):
    mj_model, _, prepared = scene
    original = mujoco.MjModel.from_xml_path(str(SCENE))
    np.testing.assert_array_equal(mj_model.geom_contype, original.geom_contype)
    assert mj_model.opt.disableflags == original.opt.disableflags
    np.testing.assert_array_equal(prepared.geom_size, original.geom_size)
    np.testing.assert_array_equal(prepared.actuator_gainprm, original.actuator_gainprm)
    assert prepared.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    assert prepared.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    # No collision pass runs in the rollout's step: MJX leaves no contacts.
    assert mjx.make_data(mjx.put_model(prepared))._impl.contact.dist.shape[0] == 0


# A robot arm on a moving cart: every filter that could hide a robot x obstacle pair is present
# (obstacle on the robot's parent body, an <exclude>, a max_geom_pairs pruning), as are pairs that
# must not be collided (ground, obstacle-obstacle, a visual-only geom on the robot).
ARM = """
<mujoco>
  <option gravity="0 0 0"><flag constraint="disable"/></option>
  <custom><numeric name="max_geom_pairs" data="1"/></custom>
  <worldbody>
    <geom name="ground" type="plane" size="5 5 0.1"/>
    <geom name="post_a" type="capsule" fromto="1 0.5 0 1 0.5 1" size="0.1"/>
    <geom name="post_b" type="capsule" fromto="-1 0.5 0 -1 0.5 1" size="0.1"/>
    <geom name="{world_extra}" type="{world_extra_type}" size="0.2 0.2 0.2" pos="3 3 0.5"/>
    <body name="cart" pos="0 0 0.3">
      <joint name="slide" type="slide" axis="1 0 0"/>
      <geom name="bumper" type="sphere" size="0.1" pos="0.3 0 0"/>
      <body name="arm">
        <joint name="hinge" type="hinge" axis="0 0 1"/>
        <geom name="link" type="capsule" fromto="0 0 0 0 0.5 0" size="0.05"/>
        <geom name="marker" type="box" size="0.05 0.05 0.05" contype="0" conaffinity="0"/>
      </body>
    </body>
  </worldbody>
  <contact><exclude body1="arm" body2="world"/></contact>
  <actuator><motor joint="hinge"/></actuator>
</mujoco>
"""


def arm_model(world_extra="crate", world_extra_type="sphere", flags='<flag constraint="disable"/>'):
    xml = ARM.format(world_extra=world_extra, world_extra_type=world_extra_type).replace(
        '<flag constraint="disable"/>', flags
    )
    return mujoco.MjModel.from_xml_string(xml)


def geom_id(m, name):
    return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)


def c_distances(m, spec, qpos, mocap_pos=None):
    """mj_geomDistance of every pair of collision.pairs(spec) at qpos, float64 (C MuJoCo)."""
    data = mujoco.MjData(m)
    data.qpos[:] = qpos
    if mocap_pos is not None:
        data.mocap_pos[:] = mocap_pos
    mujoco.mj_kinematics(m, data)
    return np.array(
        [mujoco.mj_geomDistance(m, data, r, o, 50.0, None) for r, o in collision.pairs(spec)]
    )


def test_arm_distances_match_c_mujoco_through_every_filter():
    """The obstacle on the robot's parent body, the <exclude> and the max_geom_pairs numeric
    would all hide pairs from a collision pass; the closed form computes every pair."""
    m = arm_model()
    spec = collision.resolve_obstacles(m, "arm", ["bumper"], ["post_"])
    link = geom_id(m, "link")
    assert spec.robot_geoms == (link,)
    assert spec.obstacle_geoms == tuple(
        sorted(geom_id(m, n) for n in ["bumper", "post_a", "post_b"])
    )
    prepared = collision.prepare_collision_model(m, spec)
    model = mjx.put_model(prepared)
    distances = jax.jit(
        jax.vmap(
            lambda q: distance.make_pair_distances(prepared, spec)(
                mjx.kinematics(model, mjx.make_data(model).replace(qpos=q))
            )
        )
    )
    rng = np.random.default_rng(3)
    qpos = np.column_stack([rng.uniform(-1.5, 1.5, 200), rng.uniform(-np.pi, np.pi, 200)])
    got = np.asarray(distances(jnp.asarray(qpos, jnp.float32)))
    expected = np.array([c_distances(m, spec, q) for q in qpos])
    np.testing.assert_allclose(got, expected, atol=2e-5, rtol=0)
    assert (expected < 0).any() and (expected > 0.5).any()


# The sphere, capsule, plane and ellipsoid pairs of EXACT_PAIRS (boxes and cylinders:
# tests/test_collision_box.py), with geoms offset and rotated inside their bodies, obstacles
# on the world (static), on a moving body and on a mocap body, capsules at every relative angle
# (parallel ones included) and penetrations as deep as the geoms.
EVERY_PAIR = """
<mujoco>
  <option gravity="0 0 0"><flag constraint="disable"/></option>
  <worldbody>
    <geom name="ob_plane" type="plane" size="0 0 1" pos="0 0 -0.3" euler="0.2 -0.1 0"/>
    <geom name="ob_sphere" type="sphere" size="0.3" pos="0.6 0.2 0.1"/>
    <geom name="ob_capsule" type="capsule" size="0.15 0.4" pos="-0.4 0.3 0.2" euler="0.4 1.1 0"/>
    <geom name="ob_upright" type="capsule" size="0.1 0.3" pos="0 -0.6 0"/>
    <body name="spinner" pos="0.2 0.8 0">
      <joint name="spin" type="hinge" axis="0 0 1"/>
      <geom name="ob_spin_capsule" type="capsule" size="0.1 0.5" pos="0.1 0 0"
            euler="0 1.5707963 0"/>
    </body>
    <body name="target" mocap="true" pos="-0.5 -0.5 0.3">
      <geom name="ob_mocap_sphere" type="sphere" size="0.2"/>
    </body>
    <body name="robot">
      <freejoint/>
      <geom name="r_sphere" type="sphere" size="0.12" pos="0.1 -0.05 0.02"/>
      <geom name="r_capsule" type="capsule" size="0.08 0.3" pos="-0.1 0.1 0"
            euler="0.3 0.5 0.7"/>
      <geom name="r_ellipsoid" type="ellipsoid" size="0.1 0.2 0.05" pos="0 0 -0.1"
            euler="0.5 0 0.9"/>
    </body>
  </worldbody>
</mujoco>
"""


def test_every_exact_pair_type_matches_c_mujoco():
    m = mujoco.MjModel.from_xml_string(EVERY_PAIR)
    # The ellipsoid is only exact against the plane: it gets a spec of its own (built by hand,
    # as resolve_obstacles would refuse ellipsoid-sphere pairs).
    r_ids = {n: geom_id(m, n) for n in ["r_sphere", "r_capsule", "r_ellipsoid"]}
    obstacles = [
        "ob_plane",
        "ob_sphere",
        "ob_capsule",
        "ob_upright",
        "ob_spin_capsule",
        "ob_mocap_sphere",
    ]
    spec_spheres_capsules = collision.ObstacleSpec(
        robot_geoms=(r_ids["r_sphere"], r_ids["r_capsule"]),
        obstacle_geoms=tuple(sorted(geom_id(m, n) for n in obstacles)),
        margin=0.0,
        robot_types=(int(mujoco.mjtGeom.mjGEOM_SPHERE), int(mujoco.mjtGeom.mjGEOM_CAPSULE)),
        obstacle_types=tuple(int(m.geom_type[g]) for g in sorted(geom_id(m, n) for n in obstacles)),
    )
    spec_ellipsoid = collision.ObstacleSpec(
        robot_geoms=(r_ids["r_ellipsoid"],),
        obstacle_geoms=(geom_id(m, "ob_plane"),),
        margin=0.0,
        robot_types=(int(mujoco.mjtGeom.mjGEOM_ELLIPSOID),),
        obstacle_types=(int(mujoco.mjtGeom.mjGEOM_PLANE),),
    )
    model = mjx.put_model(m)
    rng = np.random.default_rng(7)
    count = 300
    qpos = np.zeros((count, m.nq))
    qpos[:, :3] = rng.uniform(-1.0, 1.0, (count, 3))
    quat = rng.normal(size=(count, 4))
    qpos[:, 3:7] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    qpos[:, 7] = rng.uniform(-np.pi, np.pi, count)  # the spinner
    mocap = np.column_stack(
        [rng.uniform(-1, 1, count), rng.uniform(-1, 1, count), rng.uniform(-0.2, 0.6, count)]
    )
    # A few exactly parallel capsule pairs: the robot capsule aligned with the upright one.
    qpos[:20, 3:7] = 0
    for i in range(20):
        # r_capsule's local frame has euler (0.3, 0.5, 0.7); undo it so its axis is world z.
        local = np.zeros(4)
        mujoco.mju_euler2Quat(local, np.array([0.3, 0.5, 0.7]), "xyz")
        inverse = np.zeros(4)
        mujoco.mju_negQuat(inverse, local)
        qpos[i, 3:7] = inverse
    for spec in (spec_spheres_capsules, spec_ellipsoid):
        fn = distance.make_pair_distances(m, spec)
        distances = jax.jit(
            jax.vmap(
                lambda q, mp: fn(
                    mjx.kinematics(model, mjx.make_data(model).replace(qpos=q, mocap_pos=mp[None]))
                )
            )
        )
        got = np.asarray(distances(jnp.asarray(qpos, jnp.float32), jnp.asarray(mocap, jnp.float32)))
        expected = np.array([c_distances(m, spec, q, mp) for q, mp in zip(qpos, mocap)])
        np.testing.assert_allclose(got, expected, atol=5e-5, rtol=0)
        assert (expected < -0.05).sum() > 10 and (
            expected > 0.3
        ).sum() > 10  # both sides of contact


def test_body_none_takes_every_moving_collidable_geom_except_obstacles():
    m = arm_model()
    spec = collision.resolve_obstacles(m, None, ["post_a"], [])
    assert spec.robot_geoms == tuple(sorted(geom_id(m, n) for n in ["bumper", "link"]))


@pytest.mark.parametrize(
    "kwargs, field, words",
    [
        (dict(names=["post_c"]), "obstacles.geoms", ["'post_c'", "did you mean"]),
        (dict(prefixes=["pillar_"]), "obstacles.prefixes", ["'pillar_'"]),
        (dict(prefixes=[""]), "obstacles.prefixes", ["empty prefix"]),
        (dict(body="ram"), "body", ["'ram'", "did you mean 'arm'"]),
        (dict(names=["link"]), "obstacles.geoms", ["'link'", "robot"]),
        (dict(names=["marker"]), "obstacles.geoms", ["'marker'", "rigidly attached"]),
        (dict(margin=-0.1), "obstacles.margin", ["-0.1"]),
        (dict(names=[], prefixes=[]), "obstacles", ["no geom names"]),
    ],
)
def test_bad_obstacle_fields_name_the_field(kwargs, field, words):
    args = dict(body="arm", names=["post_a"], prefixes=[], margin=0.0) | kwargs
    with pytest.raises(TaskError) as error:
        collision.resolve_obstacles(
            arm_model(), args["body"], args["names"], args["prefixes"], margin=args["margin"]
        )
    message = str(error.value)
    assert message.startswith(field + ":")
    for word in words:
        assert word in message


def test_body_without_collidable_geoms_is_rejected():
    m = mujoco.MjModel.from_xml_string(
        """<mujoco><option><flag constraint="disable"/></option><worldbody>
        <geom name="post" type="capsule" fromto="1 0 0 1 0 1" size="0.1"/>
        <body name="ghost"><joint type="slide" axis="1 0 0"/>
          <geom type="sphere" size="0.1" contype="0" conaffinity="0"/></body>
        </worldbody></mujoco>"""
    )
    with pytest.raises(TaskError, match=r"^body: .*no collidable geom"):
        collision.resolve_obstacles(m, "ghost", ["post"], [])


MESH_ASSET = '<asset><mesh name="tetra" vertex="0 0 0 0.2 0 0 0 0.2 0 0 0 0.2"/></asset><worldbody>'


@pytest.mark.parametrize(
    "obstacle_type, pair, why",
    [
        ("ellipsoid", "capsule) vs obstacle geom 'crate' (ellipsoid)", "only to planes"),
        ("mesh", "capsule) vs obstacle geom 'crate' (mesh)", "iterative convex search"),
    ],
)
def test_pairs_without_a_closed_form_are_rejected_with_the_pair_and_the_fix(
    obstacle_type, pair, why
):
    xml = ARM.format(world_extra="crate", world_extra_type=obstacle_type)
    if obstacle_type == "mesh":
        xml = xml.replace("<worldbody>", MESH_ASSET).replace(
            'type="mesh" size="0.2 0.2 0.2"', 'type="mesh" mesh="tetra"'
        )
    with pytest.raises(TaskError) as error:
        collision.resolve_obstacles(mujoco.MjModel.from_xml_string(xml), "arm", ["crate"], [])
    message = str(error.value)
    assert message.startswith("obstacles.geoms:") and pair in message and why in message
    assert (
        "box or cylinder vs sphere, capsule, box, cylinder or plane" in message
        and "\n" not in message
    )


def test_a_robot_obstacle_pair_element_is_rejected_where_constraints_act():
    """An explicit <pair> bypasses the contype filter that excludes robot-obstacle contacts: with
    constraints on its force would act, so it is refused with the fix; with constraints off it
    is harmless (test_explicit_contact_pairs_change_no_distance)."""
    xml = ARM.format(world_extra="crate", world_extra_type="sphere").replace(
        "<contact>", '<contact><pair geom1="link" geom2="post_a"/>'
    )
    with pytest.raises(
        TaskError, match=r"^model: the <pair> of geoms 'post_a' and 'link' .*remove that <pair>"
    ) as error:
        collision.resolve_obstacles(
            mujoco.MjModel.from_xml_string(xml.replace('<flag constraint="disable"/>', "")),
            "arm",
            ["post_a"],
            [],
        )
    assert "\n" not in str(error.value)
    collision.resolve_obstacles(mujoco.MjModel.from_xml_string(xml), "arm", ["post_a"], [])


def test_too_many_contact_bits_to_split_are_rejected():
    """Each bit a robot and an obstacle geom collide through needs two spare ones, of 31."""
    m = arm_model(flags="")
    m.geom_conaffinity[geom_id(m, "ground")] = (
        1 << 20
    ) - 1  # used, but not between robot and obstacle
    collision.resolve_obstacles(m, "arm", ["post_a"], [])
    m.geom_contype[geom_id(m, "post_a")] = m.geom_conaffinity[geom_id(m, "link")] = (1 << 6) - 1
    with pytest.raises(
        TaskError, match=r"^model: the geoms use 20 distinct contype/conaffinity bits, 6 of them"
    ):
        collision.resolve_obstacles(m, "arm", ["post_a"], [])
    m.geom_conaffinity[geom_id(m, "ground")] = (1 << 19) - 1
    collision.resolve_obstacles(m, "arm", ["post_a"], [])  # 19 + 2 * 6 = 31


def test_explicit_contact_pairs_change_no_distance():
    """<pair> elements are collided by MuJoCo's own pass, which the prepared model switches
    off: they are accepted and leave every distance as it is."""
    paired = mujoco.MjModel.from_xml_string(
        ARM.format(world_extra="crate", world_extra_type="sphere").replace(
            "<contact>", '<contact><pair geom1="bumper" geom2="post_b"/>'
        )
    )
    plain = arm_model()
    qpos = np.array([0.4, -0.3])
    results = []
    for m in (paired, plain):
        spec = collision.resolve_obstacles(m, "arm", ["post_a", "post_b"], [])
        prepared = collision.prepare_collision_model(m, spec)
        model = mjx.put_model(prepared)
        data = mjx.kinematics(
            model, mjx.make_data(model).replace(qpos=jnp.asarray(qpos, jnp.float32))
        )
        results.append(np.asarray(distance.make_pair_distances(prepared, spec)(data)))
        np.testing.assert_allclose(results[-1], c_distances(m, spec, qpos), atol=2e-5)
    np.testing.assert_array_equal(results[0], results[1])
