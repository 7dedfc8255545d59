"""Which collision pairs the imagination computes: MJX's step with a cap for each pair of geom types.

MJX has no broadphase worth the name. It runs the collision function of every allowed geom pair at
every step, grouped by the pair's geom types. Its one knob, the `max_geom_pairs` numeric, keeps in
every group the pairs whose bounding spheres are nearest. That one cap must suit the largest need:
the limbs' 96 capsule-box pairs on the rectangles course need 16, so the chassis's 24 box-box pairs,
MJX's costliest collision function, get 16 too, though the chassis is within reach of a few boxes
at most. And a box slot's bounding sphere is a poor guide to which pairs are near: it spans the
obstacle's 0.8 m depth, and a long, low box's sphere reaches far above it.

`step` is MJX's step, stage for stage, with a collision stage that reads a cap for each pair of
geom types (`Physics.pair_caps`, given as the step's options: config.StepOptions). It
ranks the pairs of a group so capped by the exact distance from the other geom's centre to the box,
less the other geom's bounding sphere: a lower bound on the gap, as the spheres' is, but a much
tighter one. Groups without a cap of their own are culled as MJX culls them, so without pair caps
this computes what mjx.step computes, bit for bit (tests/test_pairs.py): that also guards this copy
of MJX's stage order against a change in MJX. The groups named in `Physics.planar` run
planar.py's functions in place of MJX's: box_box, capsule_box and plane_box.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp

from mjx_imagine.config import PAIR_TYPES, StepOptions
from mjx_imagine.physics import linalg, mjx_model, planar

mjx = mjx_model.import_mjx()  # mujoco.mjx, its warp notice swallowed
# The collision driver's groups and functions are not exported: the one private module used.
collision_driver = mjx_model.collision_driver()

GeomType, IntegratorType = mjx.GeomType, mjx.IntegratorType

GEOM_TYPES = {"sphere": GeomType.SPHERE, "capsule": GeomType.CAPSULE, "box": GeomType.BOX}
# The groups that Physics.planar can hand to planar.py: (its name there, the function).
PLANAR = {(GeomType.BOX, GeomType.BOX): ("box-box", planar.box_box),
          (GeomType.CAPSULE, GeomType.BOX): ("capsule-box", planar.capsule_box),
          (GeomType.PLANE, GeomType.BOX): ("plane-box", planar.plane_box)}


def _caps(options: StepOptions) -> dict:
    """{MJX group key types: cap} from the step's pair caps (Physics.pair_caps)."""
    caps = dict(options.pair_caps)
    return {(GEOM_TYPES[a], GEOM_TYPES[b]): caps[f"{a}-{b}"]
            for a, b in itertools.combinations_with_replacement(PAIR_TYPES, 2) if f"{a}-{b}" in caps}


def _box_gap(m, d, box, other):
    """Distance from each `other` geom's centre to its `box` geom, less the other's bounding sphere."""
    local = jnp.einsum("nji,nj->ni", d.geom_xmat[box], d.geom_xpos[other] - d.geom_xpos[box])
    outside = jnp.maximum(jnp.abs(local) - m.geom_size[box], 0.0)
    return jnp.linalg.norm(outside, axis=-1) - m.geom_rbound[other]


def collision(m, d, options: StepOptions):
    """MJX's collision stage (collision_driver.collision) with a cap per type pair and the box cull."""
    if mjx_model.impl(d).ncon == 0:
        return d
    default = collision_driver._numeric(m, "max_geom_pairs")
    max_points = collision_driver._numeric(m, "max_contact_points")
    caps = _caps(options)
    groups = collision_driver._contact_groups(m, d)
    for key, contact in groups.items():
        types = tuple(key.types)
        cap = caps.get(types, default)
        if cap > -1 and contact.geom.shape[0] > cap and not set(types) & collision_driver._GEOM_NO_BROADPHASE:
            g1, g2 = contact.geom.T
            gap = jnp.linalg.norm(d.geom_xpos[g2] - d.geom_xpos[g1], axis=-1) - (
                m.geom_rbound[g1] + m.geom_rbound[g2])
            if types in caps:  # a group capped on its own is ranked by the box's exact distance
                if types[0] == GeomType.BOX:
                    gap = jnp.maximum(gap, _box_gap(m, d, g1, g2))
                if types[1] == GeomType.BOX:
                    gap = jnp.maximum(gap, _box_gap(m, d, g2, g1))
            _, keep = jax.lax.top_k(-gap, k=cap)
            contact = jax.tree_util.tree_map(lambda x, keep=keep: x[keep], contact)
        func = collision_driver._COLLISION_FUNC[key.types]
        if types in PLANAR and PLANAR[types][0] in options.planar:
            func = PLANAR[types][1]
        dist, pos, frame = func(m, d, key, contact.geom)
        if func.ncon > 1:  # one entry per contact point the function returns
            contact = jax.tree_util.tree_map(lambda x, r=func.ncon: jnp.repeat(x, r, axis=0), contact)
        groups[key] = contact.replace(dist=dist, pos=pos, frame=frame)

    by_condim = {}
    for key, contact in groups.items():
        by_condim.setdefault(key.condim, []).append(contact)
    merged = []
    for condim in sorted(by_condim):
        contact = jax.tree_util.tree_map(lambda *x: jnp.concatenate(x), *by_condim[condim])
        if max_points > -1 and contact.geom.shape[0] > max_points:
            _, keep = jax.lax.top_k(-contact.dist, k=max_points)
            contact = jax.tree_util.tree_map(lambda x, keep=keep: x[keep], contact)
        merged.append(contact)
    contact = jax.tree_util.tree_map(lambda *x: jnp.concatenate(x), *merged)
    # mjx.make_data sized the contacts by the one cap; the type caps must leave at least as many.
    expected = mjx_model.contact(d).geom.shape[0]
    if contact.geom.shape[0] != expected:
        raise ValueError(f"the pair caps leave {contact.geom.shape[0]} contacts where MJX's data holds "
                         f"{expected}: set max_contact_points to at most the capped pairs' contacts")
    return mjx_model.with_impl(d, contact=contact)


def unrolled(m, fn, options: StepOptions):
    """fn(m, d) as a function of d, with the small linear algebra the options name written out
    (Physics.unrolled, linalg.py)."""
    kinds = [k for k in linalg.KINDS if k in options.unrolled]
    return linalg.unrolled(lambda d: fn(m, d), kinds) if kinds else lambda d: fn(m, d)


def _fwd_position(m, d, options: StepOptions):
    d = mjx.kinematics(m, d)
    d = mjx.com_pos(m, d)
    d = mjx.camlight(m, d)
    d = mjx.tendon(m, d)
    d = mjx.crb(m, d)
    d = mjx.tendon_armature(m, d)
    d = mjx.factor_m(m, d)
    d = collision(m, d, options)
    d = mjx.make_constraint(m, d)
    return mjx.transmission(m, d)


def step(m, d, options: StepOptions):
    """mjx.step (Euler integrator, JAX implementation) with `collision` as its collision stage, and
    its small linear algebra written out where the options ask for it (Physics.unrolled)."""
    if m.opt.integrator != IntegratorType.EULER:
        raise ValueError("the imagination integrates with Euler")
    return unrolled(m, lambda m, d: _step(m, d, options), options)(d)


def _step(m, d, options: StepOptions):
    d = _fwd_position(m, d, options)
    d = mjx.sensor_pos(m, d)
    d = mjx.fwd_velocity(m, d)
    d = mjx.sensor_vel(m, d)
    d = mjx.fwd_actuation(m, d)
    d = mjx.fwd_acceleration(m, d)
    if mjx_model.impl(d).efc_J.size == 0:
        d = d.replace(qacc=d.qacc_smooth)
    else:
        d = mjx.solve(m, d)
        d = mjx.sensor_acc(m, d)
    return mjx.euler(m, d)
