"""Box-box contacts for a planar world: the chassis against the box obstacles, as C MuJoCo finds them.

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
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mjx_imagine import world

world.import_mjx()  # mujoco.mjx's warp notice, swallowed before the private module below imports it
from mujoco.mjx._src import math as mjx_math  # noqa: E402

XZ = slice(0, 3, 2)  # x and z of a 3-vector (numpy indexing: no array at import)
NO_CONTACT = 1.0  # the distance MJX gives an empty contact slot


def _pair(c1, ax1, h1, c2, ax2, h2):
    """One pair of rectangles (centres (2,), axes (2, 2) as rows, half sizes (2,)), 2-D:
    (dist (2,), point (2, 2) on the incident box, unit normal from box 1 to box 2 (2,))."""
    axes = jnp.concatenate([ax1, ax2])  # the 4 candidate separating axes
    dc = c2 - c1
    along = axes @ dc
    overlap = (jnp.abs(axes @ ax1.T) @ h1 + jnp.abs(axes @ ax2.T) @ h2) - jnp.abs(along)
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
    facing = ax_inc @ out
    j = jnp.argmax(jnp.abs(facing))
    centre = c_inc - ax_inc[j] * jnp.sign(facing[j]) * h_inc[j]
    half = ax_inc[1 - j] * h_inc[1 - j]
    p0, p1 = centre - half, centre + half
    # Clip the incident edge p0 + s (p1 - p0), s in [0, 1], to the reference face's extent.
    u0, du = tangent @ (p0 - face), tangent @ (p1 - p0)
    oblique = jnp.abs(du) > 1e-9  # else the edge runs along the face's normal: all in or all out
    safe = jnp.where(oblique, du, 1.0)
    s_a, s_b = (-extent - u0) / safe, (extent - u0) / safe
    lo = jnp.where(oblique, jnp.maximum(jnp.minimum(s_a, s_b), 0.0), 0.0)
    hi = jnp.where(oblique, jnp.minimum(jnp.maximum(s_a, s_b), 1.0), 1.0)
    inside = (lo <= hi) & (oblique | (jnp.abs(u0) <= extent))
    points = p0 + jnp.stack([lo, hi])[:, None] * (p1 - p0)
    dist = (points - face) @ out  # < 0: the point is inside the reference box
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


def box_box(m, d, key, geom):
    """MJX's collider interface (collision_driver._COLLISION_FUNC): the contacts of every box pair in
    `geom` (n, 2), 4 slots each, pair by pair."""
    del key
    g1, g2 = geom.T
    dist, pos, n = jax.vmap(_box_box)(d.geom_xpos[g1], d.geom_xmat[g1], m.geom_size[g1],
                                      d.geom_xpos[g2], d.geom_xmat[g2], m.geom_size[g2])
    frame = jax.vmap(mjx_math.make_frame)(n.reshape(-1, 3))
    return dist.reshape(-1), pos.reshape(-1, 3), frame


box_box.ncon = 4
