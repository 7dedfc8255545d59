"""Contacts for a planar world, as C MuJoCo finds them: the chassis (box-box) and the limbs (capsule-box)
against the box obstacles, and the chassis on the floor (plane-box).

Every box of these worlds turns about y only (the robot's planar joints) and is extruded along y, so
two boxes meet as two rectangles of the x-z plane do, over the overlap of their y extents. MJX's
box-box function runs the 3-D test anyway: 15 separating axes and a clip of one face polygon
against another into 16 candidate points, four of which it keeps. Where a corner of the chassis
digs into a face, only two of those points are distinct (the corner's two ends in y), and MJX
repeats them to fill its four: one end counted three times, the other once, so the corner pushes
back about twice as stiffly as in C MuJoCo, which reports the two ends once each. Its positions lie
on the reference face, where C MuJoCo puts a contact midway between the two surfaces.

`box_box` is the 2-D test: 4 axes, then the incident edge clipped to the reference edge, which gives
at most 2 points, each reported at both ends of the y overlap. That is C MuJoCo's contact set (depth
and normal, position midway; tests/test_planar.py), in the same 4 slots as MJX's, at a fraction of
the work. It is wrong for boxes turned about x or z, which these worlds never have.

`capsule_box` is C MuJoCo's capsule-box function in the x-z plane of the box. A limb lies in that
plane, well inside the obstacle's y extent, so its segment meets the box as a segment meets a
rectangle, and of the box's 6 faces and 12 edges only 4 faces and the 4 edges along y (the
rectangle's corners) can be nearest. C MuJoCo first pushes a segment that pierces the box out along
the least-depth axis of box plus segment (the 2 face normals and the segment's own normal here),
finds the segment's point nearest the box (an end over a face, or the point nearest a corner),
and collides a sphere there; where the segment runs over a face, or crosses a corner towards one,
it adds a second sphere, as far along the segment as it stays over the box; then it shifts the
contacts back. MJX's function instead clips against all 6 faces and tests all 12 edges, and gives
one contact where C MuJoCo gives two on some poses.

`plane_box` is C MuJoCo's plane-box function for a box turned about y: a contact at each of the
box's corners below its centre that lies below the plane, at both ends in y. MJX's keeps only the
corners within 1 mm of the deepest, so a chassis tilted on the floor rests on one corner, not two.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

XZ = slice(0, 3, 2)  # x and z of a 3-vector (numpy indexing: no array at import)
# A rectangle's corners as signs of its half sizes, in C MuJoCo's order: (-x, -z), (+x, -z), ...
CORNERS = np.array([[-1.0, -1.0], [1.0, -1.0], [-1.0, 1.0], [1.0, 1.0]])
NO_CONTACT = 1.0  # the distance MJX gives an empty contact slot


def _dot(a, b):
    """a @ b over the last axis, as a multiply and a sum: these vectors and 2x2 matrices are too small
    for a matrix kernel, and no dot then reaches XLA's GPU GEMM-fusion pass (which aborted once while
    compiling this imagination on an H200, 2026-12-17: results/benchmarks/h200_compile_abort.log)."""
    return (a * b).sum(-1)


def _pair(c1, ax1, h1, c2, ax2, h2):
    """One pair of rectangles (centres (2,), axes (2, 2) as rows, half sizes (2,)), 2-D:
    (dist (2,), point (2, 2) on the incident box, unit normal from box 1 to box 2 (2,))."""
    axes = jnp.concatenate([ax1, ax2])  # the 4 candidate separating axes
    dc = c2 - c1
    along = _dot(axes, dc)
    overlap = (_dot(jnp.abs(_dot(axes[:, None], ax1)), h1) + _dot(jnp.abs(_dot(axes[:, None], ax2)), h2)
               - jnp.abs(along))
    best = jnp.argmin(overlap)  # the axis of least overlap; box 1's first on a tie, as in MJX
    normal = axes[best] * jnp.where(along[best] < 0, -1.0, 1.0)  # from box 1 to box 2
    ref1 = best < 2
    # The reference box owns the axis; its face on that axis faces the other (incident) box.
    c_ref, ax_ref, h_ref = (jnp.where(ref1, a, b) for a, b in ((c1, c2), (ax1, ax2), (h1, h2)))
    c_inc, ax_inc, h_inc = (jnp.where(ref1, b, a) for a, b in ((c1, c2), (ax1, ax2), (h1, h2)))
    out = jnp.where(ref1, normal, -normal)  # the reference face's outward normal
    k = best % 2
    face = c_ref + out * h_ref[k]
    tangent, extent = ax_ref[1 - k], h_ref[1 - k]
    # The incident face: the incident box's face most opposed to the reference face.
    facing = _dot(ax_inc, out)
    j = jnp.argmax(jnp.abs(facing))
    centre = c_inc - ax_inc[j] * jnp.sign(facing[j]) * h_inc[j]
    half = ax_inc[1 - j] * h_inc[1 - j]
    p0, p1 = centre - half, centre + half
    # Clip the incident edge p0 + s (p1 - p0), s in [0, 1], to the reference face's extent.
    u0, du = _dot(tangent, p0 - face), _dot(tangent, p1 - p0)
    oblique = jnp.abs(du) > 1e-9  # else the edge runs along the face's normal: all in or all out
    safe = jnp.where(oblique, du, 1.0)
    s_a, s_b = (-extent - u0) / safe, (extent - u0) / safe
    lo = jnp.where(oblique, jnp.maximum(jnp.minimum(s_a, s_b), 0.0), 0.0)
    hi = jnp.where(oblique, jnp.minimum(jnp.maximum(s_a, s_b), 1.0), 1.0)
    inside = (lo <= hi) & (oblique | (jnp.abs(u0) <= extent))
    points = p0 + jnp.stack([lo, hi])[:, None] * (p1 - p0)
    dist = _dot(points - face, out)  # < 0: the point is inside the reference box
    dist = jnp.where(inside & (dist < 0), dist, NO_CONTACT)
    return dist, points - out * (0.5 * dist[:, None]), normal


def _box_box(pos1, mat1, size1, pos2, mat2, size2):
    """One planar box pair in 3-D: 4 contacts (dist, pos, normal), the 2-D points at both y ends."""
    dist, mid, normal = _pair(pos1[XZ], mat1[XZ][:, XZ].T, size1[XZ], pos2[XZ], mat2[XZ][:, XZ].T, size2[XZ])
    y_lo = jnp.maximum(pos1[1] - size1[1], pos2[1] - size2[1])
    y_hi = jnp.minimum(pos1[1] + size1[1], pos2[1] + size2[1])
    dist = jnp.where(y_lo <= y_hi, dist, NO_CONTACT)
    dist4 = jnp.repeat(dist, 2)
    pos4 = jnp.stack([jnp.array([p[0], y, p[1]]) for p in (mid[0], mid[1]) for y in (y_lo, y_hi)])
    n3 = jnp.array([normal[0], 0.0, normal[1]])
    return dist4, pos4, jnp.tile(n3, (4, 1))


def _sphere_rect(c, r, s):
    """C MuJoCo's sphere-box contact in the box's frame, 2-D (centre c, radius r, half sizes s):
    (dist, position, unit normal from the sphere to the box), however far apart."""
    clamped = jnp.clip(c, -s, s)
    gap = jnp.linalg.norm(clamped - c)
    outside = gap > 0
    toward = (clamped - c) / jnp.where(outside, gap, 1.0)
    # A centre inside leaves through the nearest face, first of -x, +x, -z, +z on a tie.
    faces = jnp.abs(jnp.stack([-s[0] - c[0], s[0] - c[0], -s[1] - c[1], s[1] - c[1]]))
    k = jnp.argmin(faces)
    inward = jnp.zeros(2).at[k // 2].set(jnp.where(k % 2 == 1, -1.0, 1.0))
    dist = jnp.where(outside, gap - r, -faces[k] - r)
    pos = jnp.where(outside, 0.5 * (clamped + c + toward * r), c + inward * (0.5 * (r - faces[k])))
    return dist, pos, jnp.where(outside, toward, inward)


def _sphere_params(c, h, s):
    """Where C MuJoCo puts its spheres on a segment c + t h (t in [-1, 1]) beside a rectangle of half
    sizes s, box frame, 2-D: (t of the first, t of the second, whether there is a second)."""
    ends = jnp.stack([c - h, c + h])
    clamped = jnp.clip(ends, -s, s)
    out = clamped != ends
    # An end outside the box in one axis at most lies over a face (or inside): its distance counts.
    far = (2 * (jnp.linalg.norm(h) + s.sum())) ** 2
    d_end = jnp.where(out.sum(axis=1) <= 1, ((clamped - ends) ** 2).sum(axis=1), far)
    end = (d_end[1] < d_end[0]).astype(jnp.int32)  # the first end on a tie
    face = jnp.argmax(out[end])  # the axis of the face it lies over (if out at all)
    over_face = out[end].any()
    # The rectangle's corners (the box's edges along y), each against the segment's nearest point.
    corners = CORNERS * s
    t = jnp.clip(_dot(corners - c, h) / _dot(h, h), -1.0, 1.0)
    d_corner = ((corners - c - t[:, None] * h) ** 2).sum(axis=1)
    k = jnp.argmin(d_corner)
    at_corner = d_corner[k] < d_end[end] - 1e-15
    t1 = jnp.where(at_corner, t[k], 2.0 * end - 1.0)

    # Over a face: from that end toward the other, up to the first side line of the face crossed.
    toward = 1.0 - 2.0 * end  # +1: the end at t = -1 is the nearer
    side = 1 - face
    h_side = jnp.where(h[side] != 0, h[side], 1.0)
    cross = (jnp.stack([s[side], -s[side]]) - ends[end][side]) / h_side * toward
    cross = jnp.where((h[side] != 0) & (cross > 0), cross, 2.0)
    face_t2 = t1 + toward * jnp.minimum(2.0, cross.min())

    # At a corner: a segment crossing it (its axis signs agree with the corner's in one axis only)
    # goes on over the face it runs most along, toward the box, at most the box's width further.
    flip = (h > 0) ^ (corners[k] > 0)
    crossing = flip[0] != flip[1]
    main = (jnp.abs(h[1]) > jnp.abs(h[0])).astype(jnp.int32)
    onward = jnp.where(flip[main], 1.0, -1.0)
    run = jnp.minimum(1.0 - onward * t1, 2 * s[main] / jnp.abs(h[main]))
    corner_t2 = t1 + onward * run

    t2 = jnp.where(at_corner, corner_t2, face_t2)
    return t1, t2, jnp.where(at_corner, crossing, over_face)


def _capsule_box(pos1, mat1, size1, pos2, mat2, size2):
    """One capsule (geom 1) and a box turned about y, in 3-D: 2 contacts (dist, pos, normal from the
    capsule to the box), each a sphere of the capsule's radius on its segment against the box."""
    rot = mat2[XZ][:, XZ]  # the box's x and z axes (columns), in the world's x-z
    r, half = size1[0], size1[1]
    c = _dot(rot.T, (pos1 - pos2)[XZ])
    u = _dot(rot.T, mat1[XZ, 2])
    h, s = u * half, size2[XZ]
    # A segment that pierces the box is first shifted out along the axis of least depth (the box's
    # two face normals and the segment's own) until the capsule's surface just touches the box.
    axes = jnp.stack([jnp.array([1.0, 0.0]), jnp.array([0.0, 1.0]), jnp.stack([u[1], -u[0]])])
    along = _dot(axes, c)
    depth = _dot(jnp.abs(axes), s) + half * jnp.abs(_dot(axes, u)) - jnp.abs(along)
    k = jnp.argmin(depth)
    away = axes[k] * jnp.where(along[k] < 0, -1.0, 1.0)
    shift = jnp.where(depth[k] > 0, depth[k] + r, 0.0)
    c = c + away * shift
    t1, t2, second = _sphere_params(c, h, s)
    dist, pos, normal = [], [], []
    for t, keep in ((t1, True), (t2, second)):
        d, p, n = _sphere_rect(c + t * h, r, s)
        d = d - shift  # shifted back
        dist.append(jnp.where(keep & (d <= 0), d, NO_CONTACT))
        xz = pos2[XZ] + _dot(rot, p - away * (0.5 * shift))
        pos.append(jnp.stack([xz[0], pos1[1] + t * half * mat1[1, 2], xz[1]]))
        n = _dot(rot, n)
        normal.append(jnp.stack([n[0], 0.0, n[1]]))
    return jnp.stack(dist), jnp.stack(pos), jnp.stack(normal)


def _plane_box(pos1, mat1, size1, pos2, mat2, size2):
    """A plane (geom 1, normal in x-z) and a box turned about y: C MuJoCo's contacts, 4 slots (dist,
    pos, normal from the plane to the box): the box's two corners below its centre, at both y ends."""
    del size1
    n = mat1[:, 2]
    rot = mat2[XZ][:, XZ]
    corners = CORNERS * size2[XZ]
    offset = _dot(corners[:, None], rot)  # each corner from the box's centre, world x-z
    low = _dot(offset, n[XZ])  # the corner's height over the centre along the normal
    below = jnp.argsort(low)[:2]  # the two of an opposite pair each that lie below the centre
    dist = _dot(pos2 - pos1, n) + low[below]
    out = []
    for k in range(2):
        for y in (-size2[1], size2[1]):
            corner = pos2 + jnp.stack([offset[below[k], 0], y, offset[below[k], 1]])
            out.append((jnp.where((dist[k] <= 0) & (low[below[k]] <= 0), dist[k], NO_CONTACT),
                        corner - n * (0.5 * dist[k])))
    return jnp.stack([d for d, _ in out]), jnp.stack([p for _, p in out]), jnp.tile(n, (4, 1))


def _frame(n):
    """Contact frames (k, 3, 3) for unit normals n (k, 3) in the x-z plane: the rows are the normal,
    +y and their cross product, as mjx's math.make_frame builds them when n_y = 0 (without its
    dot products and normalisations)."""
    zero, one = jnp.zeros_like(n[:, 0]), jnp.ones_like(n[:, 0])
    return jnp.stack([n, jnp.stack([zero, one, zero], -1), jnp.stack([-n[:, 2], zero, n[:, 0]], -1)], 1)


def _collider(pair, ncon):
    """MJX's collider interface (collision_driver._COLLISION_FUNC) from a one-pair function: the
    contacts of every pair in `geom` (n, 2), `ncon` slots each, pair by pair."""
    def collide(m, d, key, geom):
        del key
        g1, g2 = geom.T
        dist, pos, n = jax.vmap(pair)(d.geom_xpos[g1], d.geom_xmat[g1], m.geom_size[g1],
                                      d.geom_xpos[g2], d.geom_xmat[g2], m.geom_size[g2])
        return dist.reshape(-1), pos.reshape(-1, 3), _frame(n.reshape(-1, 3))

    collide.ncon = ncon
    return collide


box_box = _collider(_box_box, 4)  # the chassis against box obstacles
capsule_box = _collider(_capsule_box, 2)  # the limbs against them
plane_box = _collider(_plane_box, 4)  # the chassis against the floor
