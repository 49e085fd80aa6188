"""Closed-form signed distances of box and cylinder geoms, for ``mjx_mppi.tasks._distance``.

Every function takes two batches of k posed geoms (objects with ``pos (k, 3)``, ``mat (k, 3, 3)``
row-major with the local axes as columns, ``size (k, 3)``, as ``distance`` builds them) and
returns (k,) signed distances in metres, negative when the geoms overlap. Box: half-sizes
``size[0:3]``. Cylinder: radius ``size[0]``, half-height ``size[1]`` along local z. Sphere:
radius ``size[0]``. Capsule: radius ``size[0]``, half-length ``size[1]`` along local z.

Exact (the signed distance of the two solids: the separation, or minus the penetration depth):
``sphere_box``, ``capsule_box``, ``box_box``, ``sphere_cylinder``. A separated segment-box
distance is the minimum of a convex piecewise quadratic, solved piece by piece
(``_segment_box_gap``); an overlap of polytopes is resolved by the separating-axis theorem with
the complete axis set (face normals and edge cross products), which gives minus the
penetration depth exactly.

Conservative (a lower bound, never larger than the true signed distance, so never larger than
``mj_geomDistance`` and never "feasible" when penetrating): ``capsule_cylinder``,
``cylinder_box``, ``cylinder_cylinder``. They rest on one inequality: for any unit direction u,
the gap between the two geoms' projections onto u, ``|u . (c_b - c_a)| - h_a(u) - h_b(u)`` with
``h`` the support half-width, is at most their signed distance (a separating axis when apart;
when they overlap, the overlap along u is at least the penetration depth). The bound is the
largest gap over candidate directions, raised by a compass search on the unit sphere
(``_largest_gap``); each direction tried is a valid bound, so the search cannot break it.
Candidates: the box faces, the cylinder axes and cross products, the radial directions of the
segments' end points, and the cylinder's outward normal at the point of a segment (the
capsule's core, a box edge, the other cylinder's axis) deepest in it, found by bisection on the
derivative of the cylinder's convex signed distance along the segment. For capsule-cylinder and
cylinder-box the candidates contain the separating direction whenever the geoms are apart (a
closest point lies on a box face, whose normal is a candidate, or on a segment), so there the
bound is exact up to the bisection (2^-16 of the segment). Measured in float32 over 600 random
poses against ``mj_geomDistance`` (tests/test_collision_box.py): apart, within 2e-6 m
(capsule-cylinder), 1.1e-5 m (cylinder-box), 3.5e-6 m (cylinder-cylinder; asserted for all
three: 99 % within 1e-5 m, every pose within 1e-3 m); in penetration the median depth is exact
(< 1e-6 m) and the deepest overestimate seen is 9 mm. Cost on a 2-core CPU, per pair and state:
sphere-box and sphere-cylinder 0.05 us, capsule-box 1.3 us, capsule-cylinder 6 us, box-box
14 us, cylinder-cylinder 18 us, cylinder-box 42 us (an MJX Dubins step is about 1.6 us per
sample).

This module is the lowest geometric layer: it imports no module of the package.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

_TINY = 1e-12
_BISECTIONS = 16
_SEARCH_STEPS = 16

# The 12 edges of the box [-1, 1]^3: start corner (12, 3) and direction (12, 3), scaled by the
# half-sizes. Edge along axis i: that coordinate runs from -1 to 1, the other two take every sign.
_EDGE_START = np.array(
    [
        np.insert(np.array(signs, float), axis, -1.0)
        for axis in range(3)
        for signs in [(-1, -1), (-1, 1), (1, -1), (1, 1)]
    ]
)
_EDGE_DIRECTION = np.repeat(2.0 * np.eye(3), 4, axis=0)


def _to_local(g, x):
    """World points x (k, ..., 3) -> coordinates in the frames of geoms g (k batch)."""
    offset = x - g.pos.reshape(g.pos.shape[:1] + (1,) * (x.ndim - 2) + (3,))
    return jnp.einsum("kji,k...j->k...i", g.mat, offset)


def _rotate_to_local(g, v):
    """World directions v (k, ..., 3) -> directions in the frames of geoms g."""
    return jnp.einsum("kji,k...j->k...i", g.mat, v)


def box_half_width(half_sizes, u_local):
    """(k, n) support half-widths of boxes (half-sizes (k, 3)) along unit directions (k, n, 3)
    in the box frames."""
    return jnp.sum(half_sizes[:, None] * jnp.abs(u_local), axis=-1)


def cylinder_half_width(size, u_local):
    """(k, n) support half-widths of cylinders (size (k, 3)) along unit directions (k, n, 3) in
    the cylinder frames (axis local z)."""
    # |u_xy| rather than sqrt(1 - u_z^2), which loses half the digits near the axis.
    radial = jnp.sqrt(u_local[..., 0] ** 2 + u_local[..., 1] ** 2)
    return size[:, None, 0] * radial + size[:, None, 1] * jnp.abs(u_local[..., 2])


def _box_sdf(half_sizes, q):
    """(k,) signed distances of local points q (k, 3) to boxes |x_i| <= half_sizes_i (k, 3)."""
    excess = jnp.abs(q) - half_sizes
    outside = jnp.sqrt(jnp.sum(jnp.maximum(excess, 0.0) ** 2, axis=-1))
    return outside + jnp.minimum(jnp.max(excess, axis=-1), 0.0)


def _cylinder_sdf(size, q):
    """(signed distance (...), outward unit normal (..., 3) or 0) of cylinder-local points q
    (..., 3) to cylinders of radius size[..., 0] and half-height size[..., 1]. The normal is a
    subgradient of the (convex) signed distance: the direction from the nearest surface point
    outside, the normal of the nearest face inside."""
    rho = jnp.sqrt(q[..., 0] ** 2 + q[..., 1] ** 2)
    radial = q[..., :2] / jnp.where(rho > _TINY, rho, 1.0)[..., None]
    radial = jnp.where((rho > _TINY)[..., None], radial, 0.0)
    w = jnp.stack([rho - size[..., 0], jnp.abs(q[..., 2]) - size[..., 1]], axis=-1)
    w_out = jnp.maximum(w, 0.0)
    out = jnp.sqrt(jnp.sum(w_out * w_out, axis=-1))
    sign_z = jnp.where(q[..., 2] >= 0, 1.0, -1.0)
    weights = jnp.where(
        (out > _TINY)[..., None],
        w_out / jnp.where(out > _TINY, out, 1.0)[..., None],
        jnp.where((w[..., :1] > w[..., 1:]), jnp.array([1.0, 0.0]), jnp.array([0.0, 1.0])),
    )
    normal = jnp.concatenate(
        [weights[..., :1] * radial, (weights[..., 1] * sign_z)[..., None]], axis=-1
    )
    return out + jnp.minimum(jnp.max(w, axis=-1), 0.0), normal


# An optimal sorting network for 6 values (12 compare-exchanges; sorts every 0/1 input, hence
# every input): on a CPU far cheaper than a batched sort of many short rows.
_SORT6 = (
    (0, 5),
    (1, 3),
    (2, 4),
    (1, 2),
    (3, 4),
    (0, 3),
    (2, 5),
    (0, 1),
    (2, 3),
    (4, 5),
    (1, 2),
    (3, 4),
)


def _sorted6(x):
    """(..., 6) -> the same values in ascending order along the last axis."""
    v = [x[..., i] for i in range(6)]
    for i, j in _SORT6:
        v[i], v[j] = jnp.minimum(v[i], v[j]), jnp.maximum(v[i], v[j])
    return jnp.stack(v, axis=-1)


def _segment_box_gap(p0, d, half_sizes):
    """(...,) exact distances from segments p0 + t d, t in [0, 1] (box-local, (..., 3) each), to
    boxes |x_i| <= half_sizes_i (broadcast against them); 0 where they meet.

    The squared distance along the segment is a convex piecewise quadratic in t, with knots
    where a coordinate crosses a face (at most 6). On each of the 7 pieces the minimiser of its
    quadratic, clipped to the piece, is a candidate; the smallest point-box distance over the
    candidates is the minimum.
    """
    h = half_sizes
    moving = jnp.abs(d) > _TINY
    safe_d = jnp.where(moving, d, 1.0)
    knots = jnp.where(
        jnp.concatenate([moving, moving], -1),
        jnp.concatenate([(h - p0) / safe_d, (-h - p0) / safe_d], -1),
        0.0,
    )
    zeros = jnp.zeros(p0.shape[:-1] + (1,), p0.dtype)
    knots = jnp.concatenate([zeros, _sorted6(jnp.clip(knots, 0.0, 1.0)), zeros + 1.0], -1)  # (k, 8)
    lo, hi = knots[..., :-1], knots[..., 1:]
    x_mid = p0[..., None, :] + (0.5 * (lo + hi))[..., None] * d[..., None, :]  # (k, 7, 3)
    above, below = x_mid > h[..., None, :], x_mid < -h[..., None, :]
    offset = jnp.where(above, (p0 - h)[..., None, :], jnp.where(below, (p0 + h)[..., None, :], 0.0))
    slope = jnp.where(above | below, d[..., None, :], 0.0)
    a = jnp.sum(slope * slope, -1)
    t = jnp.clip(-jnp.sum(slope * offset, -1) / jnp.where(a > 0, a, 1.0), lo, hi)
    x = p0[..., None, :] + t[..., None] * d[..., None, :]
    excess = jnp.maximum(jnp.abs(x) - h[..., None, :], 0.0)
    return jnp.min(jnp.sqrt(jnp.sum(excess * excess, -1)), axis=-1)


def _unit(v):
    """(directions v (..., 3) normalised, mask (...) of those long enough to normalise)."""
    length = jnp.sqrt(jnp.sum(v * v, -1))
    ok = length > 1e-6
    return v / jnp.where(ok, length, 1.0)[..., None], ok


def _best_gap(centre, u, ok, half_widths):
    """(k,) the largest projection gap ``|u . centre| - sum of half-widths`` over the candidate
    unit directions u (k, n, 3) where ``ok`` (k, n); ``centre`` (k, 3) is the second geom's
    centre in the first's frame, ``half_widths`` (k, n) the sum of both support half-widths."""
    gap = jnp.abs(jnp.einsum("kni,ki->kn", u, centre)) - half_widths
    return jnp.max(jnp.where(ok, gap, -jnp.inf), axis=-1)


def _segment_axes(d):
    """(k, 6, 3) separating-axis candidates of a segment with direction d (k, 3) against an
    axis-aligned box: the face normals and d x each of them."""
    eye = jnp.broadcast_to(jnp.eye(3, dtype=d.dtype), d.shape[:1] + (3, 3))
    return jnp.concatenate([eye, jnp.cross(d[:, None], eye)], axis=1)


def sphere_box(a, b):
    """(k,) exact signed distances between spheres a and boxes b."""
    return _box_sdf(b.size, _to_local(b, a.pos)) - a.size[:, 0]


def capsule_box(a, b):
    """(k,) exact signed distances between capsules a and boxes b: the segment-box distance
    when apart, minus the separating-axis overlap (the penetration depth) when they meet."""
    half = a.mat[:, :, 2] * a.size[:, 1:2]
    p0 = _to_local(b, a.pos - half)
    d = _rotate_to_local(b, 2.0 * half)
    u, ok = _unit(_segment_axes(d))
    widths = box_half_width(b.size, u) + 0.5 * jnp.abs(jnp.einsum("kni,ki->kn", u, d))
    overlap = _best_gap(p0 + 0.5 * d, u, ok, widths)
    return jnp.where(overlap > 0, _segment_box_gap(p0, d, b.size), overlap) - a.size[:, 0]


def _edges(g, frame):
    """(start (k, 12, 3), direction (k, 12, 3)) of the edges of boxes g in the frames of geoms
    ``frame``."""
    start = g.pos[:, None] + jnp.einsum("kij,knj->kni", g.mat, _EDGE_START * g.size[:, None])
    direction = jnp.einsum("kij,knj->kni", g.mat, _EDGE_DIRECTION * g.size[:, None])
    return _to_local(frame, start), _rotate_to_local(frame, direction)


def _edges_to_box(edges_of, box):
    """(k,) smallest exact distance from the 12 edges of boxes ``edges_of`` to boxes ``box``."""
    p0, d = _edges(edges_of, box)
    return jnp.min(_segment_box_gap(p0, d, box.size[:, None]), axis=-1)


def _corners_to_box(corners_of, box):
    """(k,) smallest distance from the 8 corners of boxes ``corners_of`` to boxes ``box``."""
    start, direction = _edges(corners_of, box)
    corners = jnp.concatenate(
        [start[:, :4], start[:, :4] + direction[:, :4]], axis=1
    )  # the x edges' ends
    excess = jnp.maximum(jnp.abs(corners) - box.size[:, None], 0.0)
    return jnp.min(jnp.sqrt(jnp.sum(excess * excess, -1)), axis=-1)


def box_box(a, b):
    """(k,) exact signed distances between boxes a and b: when apart, the smaller of the
    distances from b's 12 edges to a and from a's 8 corners to b (a closest pair always has a
    point on an edge of b or a corner of a, or an equally close one that does); when they
    overlap, minus the separating-axis overlap over the 15 axes (3 + 3 face normals, 9 edge
    cross products), which is the penetration depth."""
    axes_b = _rotate_to_local(
        a, jnp.swapaxes(b.mat, 1, 2)
    )  # (k, 3, 3), rows = b's axes in a's frame
    eye = jnp.broadcast_to(jnp.eye(3, dtype=axes_b.dtype), axes_b.shape)
    cross = jnp.cross(eye[:, :, None], axes_b[:, None, :]).reshape(-1, 9, 3)
    u, ok = _unit(jnp.concatenate([eye, axes_b, cross], axis=1))  # (k, 15, 3) in a's frame
    widths = box_half_width(a.size, u) + box_half_width(
        b.size, jnp.einsum("kni,kji->knj", u, axes_b)
    )
    overlap = _best_gap(_to_local(a, b.pos), u, ok, widths)
    gap = jnp.minimum(_edges_to_box(b, a), _corners_to_box(a, b))
    return jnp.where(overlap > 0, gap, overlap)


def sphere_cylinder(a, b):
    """(k,) exact signed distances between spheres a and cylinders b."""
    return _cylinder_sdf(b.size, _to_local(b, a.pos))[0] - a.size[:, 0]


def _deepest_normal(size, p0, d):
    """(k, n, 3) the cylinders' outward normals at the points of segments p0 + t d
    (cylinder-local, (k, n, 3)) where the cylinders' signed distance is smallest.

    The signed distance of a convex set is convex, so along a segment it is minimised by
    bisecting on the sign of its derivative (the normal dotted with d).
    """
    size = size[:, None]

    def halve(_, bounds):
        lo, hi = bounds
        mid = 0.5 * (lo + hi)
        _, normal = _cylinder_sdf(size, p0 + mid[..., None] * d)
        rising = jnp.sum(normal * d, -1) > 0
        return jnp.where(rising, lo, mid), jnp.where(rising, mid, hi)

    zeros = jnp.zeros(p0.shape[:-1], p0.dtype)
    lo, hi = jax.lax.fori_loop(0, _BISECTIONS, halve, (zeros, zeros + 1.0))
    return _cylinder_sdf(size, p0 + (0.5 * (lo + hi))[..., None] * d)[1]


def _cylinder_candidates(p0, d):
    """(k, 3n + 1, 3) candidate directions (not normalised) against cylinders for segments p0 + t
    d (cylinder-local, (k, n, 3)): the axis, and per segment axis x d and the radial directions
    of its end points, which are the best directions among the cylinder side's normals."""
    z = jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0], d.dtype), d.shape)
    radial = jnp.array([1.0, 1.0, 0.0], d.dtype)
    return jnp.concatenate([z[:, :1], jnp.cross(z, d), p0 * radial, (p0 + d) * radial], axis=1)


def _largest_gap(gap, candidates):
    """(k,) the largest projection gap ``gap(u) -> (k, n)`` over the candidate directions (k, n,
    3) (normalised here; too short ones skipped), raised further by a compass search on the unit
    sphere around the best. Every direction tried gives a valid lower bound, so the search only
    tightens it (in penetration, where a deepest direction can lie between the candidates)."""
    u, ok = _unit(candidates)
    gaps = jnp.where(ok, gap(u), -jnp.inf)
    best = jnp.take_along_axis(u, jnp.argmax(gaps, -1)[:, None, None], axis=1)[:, 0]
    other = jnp.where(
        jnp.abs(best[:, :1]) < 0.6, jnp.array([1.0, 0.0, 0.0]), jnp.array([0.0, 1.0, 0.0])
    )

    def search(_, state):
        u, value, step, other = state
        t1 = _unit(jnp.cross(u, other))[0]
        t2 = jnp.cross(u, t1)
        moves = jnp.stack(
            [t1, -t1, t2, -t2, t1 + t2, t1 - t2, t2 - t1, -t1 - t2], axis=1
        )  # 8 compass points
        trial = _unit(u[:, None] + step[:, None, None] * moves)[0]
        trial_gaps = gap(trial)
        better = jnp.max(trial_gaps, -1) > value
        moved = jnp.take_along_axis(trial, jnp.argmax(trial_gaps, -1)[:, None, None], axis=1)[:, 0]
        return (
            jnp.where(better[:, None], moved, u),
            jnp.maximum(value, jnp.max(trial_gaps, -1)),
            jnp.where(better, step, 0.5 * step),
            jnp.where(better[:, None], t1, other),
        )

    state = (best, jnp.max(gaps, -1), jnp.full(best.shape[:1], 0.25, best.dtype), other)
    return jax.lax.fori_loop(0, _SEARCH_STEPS, search, state)[1]


def capsule_cylinder(a, b):
    """(k,) conservative signed distances between capsules a and cylinders b (module
    docstring): exact when apart, never larger in penetration."""
    half = a.mat[:, :, 2] * a.size[:, 1:2]
    p0 = _to_local(b, a.pos - half)[:, None]
    d = _rotate_to_local(b, 2.0 * half)[:, None]
    centre = p0[:, 0] + 0.5 * d[:, 0]

    def gap(u):
        return (
            jnp.abs(jnp.einsum("kni,ki->kn", u, centre))
            - cylinder_half_width(b.size, u)
            - 0.5 * jnp.abs(jnp.einsum("kni,ki->kn", u, d[:, 0]))
        )

    candidates = jnp.concatenate(
        [_deepest_normal(b.size, p0, d), _cylinder_candidates(p0, d)], axis=1
    )
    return _largest_gap(gap, candidates) - a.size[:, 0]


def cylinder_box(a, b):
    """(k,) conservative signed distances between cylinders a and boxes b (module docstring):
    candidates are the box's face normals and edge-deepest cylinder normals (one of which is the
    separating direction when apart), the cylinder axis and its cross products with the box axes."""
    p0, d = _edges(b, a)  # (k, 12, 3) in the cylinder's frame
    axes_b = _rotate_to_local(
        a, jnp.swapaxes(b.mat, 1, 2)
    )  # (k, 3, 3), rows = box axes in a's frame
    centre = _to_local(a, b.pos)

    def gap(u):
        return (
            jnp.abs(jnp.einsum("kni,ki->kn", u, centre))
            - cylinder_half_width(a.size, u)
            - box_half_width(b.size, jnp.einsum("kni,kji->knj", u, axes_b))
        )

    candidates = [_deepest_normal(a.size, p0, d), axes_b, _cylinder_candidates(p0, d)]
    return _largest_gap(gap, jnp.concatenate(candidates, axis=1))


def cylinder_cylinder(a, b):
    """(k,) conservative signed distances between cylinders a and b (module docstring):
    candidates are both axes, their cross product, the centre line and, for each cylinder's
    axis segment, the other cylinder's normal where that segment is deepest in it."""
    axes_b = _rotate_to_local(
        a, jnp.swapaxes(b.mat, 1, 2)
    )  # (k, 3, 3), rows = b's axes in a's frame
    centre = _to_local(a, b.pos)
    seg_b0, seg_bd = centre - axes_b[:, 2] * b.size[:, 1:2], 2.0 * axes_b[:, 2] * b.size[:, 1:2]
    seg_a0 = _to_local(b, a.pos - a.mat[:, :, 2] * a.size[:, 1:2])[:, None]
    seg_ad = _rotate_to_local(b, 2.0 * a.mat[:, :, 2] * a.size[:, 1:2])[:, None]
    normal_in_b = jnp.einsum("kni,kij->knj", _deepest_normal(b.size, seg_a0, seg_ad), axes_b)

    def gap(u):
        return (
            jnp.abs(jnp.einsum("kni,ki->kn", u, centre))
            - cylinder_half_width(a.size, u)
            - cylinder_half_width(b.size, jnp.einsum("kni,kji->knj", u, axes_b))
        )

    candidates = [
        _deepest_normal(a.size, seg_b0[:, None], seg_bd[:, None]),
        normal_in_b,
        _cylinder_candidates(seg_b0[:, None], seg_bd[:, None]),
        axes_b[:, 2:],
        centre[:, None],
    ]
    return _largest_gap(gap, jnp.concatenate(candidates, axis=1))
