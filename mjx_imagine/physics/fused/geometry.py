"""The fused kernel's contact functions: C MuJoCo's primitive pairs for geoms turned about y, as Warp
functions of one thread.

A point is (x, y, z) with y the fixed offset from the plane; a geom's turn about y maps its local
(x, z) to the world's by rot(). Each pair function gives up to 4 contacts as two 4x4 matrices, a
row per slot: (dist, x, y, z) and (normal from geom 1 to geom 2, 0), and the slots it filled; a
slot's contact counts where its dist is within the pair's margin. Geom 1 is the geom of the lower
MuJoCo type (plane < sphere < capsule < box), as in MuJoCo. The pairs of boxes follow planar.py,
which states how they match C MuJoCo (and where MJX differs); the others are MJX's
collision_primitive functions, which match C MuJoCo's.
"""


import warp as wp

NO_CONTACT = 1.0  # a slot's dist when it holds no contact (any margin here is far below it)


@wp.func
def rot(c: float, s: float, v: wp.vec2):
    """A local (x, z) turned about y by the angle of cosine c and sine s, into the world's."""
    return wp.vec2(c * v[0] + s * v[1], -s * v[0] + c * v[1])


@wp.func
def unrot(c: float, s: float, v: wp.vec2):
    """The inverse of rot."""
    return wp.vec2(c * v[0] - s * v[1], s * v[0] + c * v[1])


@wp.func
def perp(r: wp.vec2):
    """y x r in the x-z plane: the velocity of a point at r from a unit turn about +y."""
    return wp.vec2(r[1], -r[0])


@wp.func
def put(a: wp.mat44, b: wp.mat44, k: int, dist: float, p: wp.vec3, n: wp.vec3):
    a[k, 0] = dist
    a[k, 1] = p[0]
    a[k, 2] = p[1]
    a[k, 3] = p[2]
    b[k, 0] = n[0]
    b[k, 1] = n[1]
    b[k, 2] = n[2]
    return a, b


@wp.func
def empty():
    a = wp.mat44()
    for k in range(4):
        a[k, 0] = NO_CONTACT
    return a


@wp.func
def plane_sphere(pp: wp.vec3, pn: wp.vec3, c: wp.vec3, r: float):
    a = empty()
    b = wp.mat44()
    dist = wp.dot(c - pp, pn) - r
    a, b = put(a, b, 0, dist, c - pn * (r + 0.5 * dist), pn)
    return a, b, 1


@wp.func
def plane_capsule(pp: wp.vec3, pn: wp.vec3, c: wp.vec3, axis: wp.vec3, r: float, half: float):
    """The segment's two end spheres against the plane (MJX's order: +axis end first)."""
    a = empty()
    b = wp.mat44()
    for k in range(2):
        e = c + axis * (half * (1.0 - 2.0 * float(k)))
        dist = wp.dot(e - pp, pn) - r
        a, b = put(a, b, k, dist, e - pn * (r + 0.5 * dist), pn)
    return a, b, 2


@wp.func
def sphere_sphere(c1: wp.vec3, r1: float, c2: wp.vec3, r2: float):
    """(dist, position, normal from 1 to 2) of two spheres."""
    d = c2 - c1
    length = wp.length(d)
    n = wp.vec3(1.0, 0.0, 0.0)
    if length > 0.0:
        n = d / length
    dist = length - (r1 + r2)
    return dist, c1 + n * (r1 + 0.5 * dist), n


@wp.func
def sphere_sphere4(c1: wp.vec3, r1: float, c2: wp.vec3, r2: float):
    a = empty()
    b = wp.mat44()
    dist, p, n = sphere_sphere(c1, r1, c2, r2)
    a, b = put(a, b, 0, dist, p, n)
    return a, b, 1


@wp.func
def sphere_capsule(c: wp.vec3, r: float, cc: wp.vec3, axis: wp.vec3, rc: float, half: float):
    """The sphere against the capsule segment's point nearest its centre (MJX's closest_segment_point)."""
    p0 = cc - axis * half
    ab = axis * (2.0 * half)
    t = wp.clamp(wp.dot(c - p0, ab) / (wp.dot(ab, ab) + 1e-6), 0.0, 1.0)
    a = empty()
    b = wp.mat44()
    dist, p, n = sphere_sphere(c, r, p0 + ab * t, rc)
    a, b = put(a, b, 0, dist, p, n)
    return a, b, 1


@wp.func
def sphere_box(c: wp.vec3, r: float, bc: wp.vec3, bcos: float, bsin: float, s: wp.vec3):
    """A sphere (geom 1) and a box (geom 2) turned about y: C MuJoCo's sphere-box, the normal from the
    sphere to the box (planar.py's _sphere_rect with the y faces)."""
    xz = unrot(bcos, bsin, wp.vec2(c[0] - bc[0], c[2] - bc[2]))
    loc = wp.vec3(xz[0], c[1] - bc[1], xz[1])
    cl = wp.vec3(wp.clamp(loc[0], -s[0], s[0]), wp.clamp(loc[1], -s[1], s[1]), wp.clamp(loc[2], -s[2], s[2]))
    gap = wp.length(cl - loc)
    dist = float(0.0)
    pos = wp.vec3()
    n = wp.vec3()
    if gap > 0.0:
        n = (cl - loc) / gap
        dist = gap - r
        pos = 0.5 * (cl + loc + n * r)
    else:
        # A centre inside leaves through the nearest face, first of -x, +x, -y, +y, -z, +z on a tie.
        best = float(1e30)
        k = int(0)
        for i in range(6):
            ax = i // 2
            f = wp.abs(s[ax] - loc[ax])
            if i % 2 == 0:
                f = wp.abs(-s[ax] - loc[ax])
            if f < best:
                best = f
                k = i
        sign = float(1.0)
        if k % 2 == 1:
            sign = -1.0
        n = wp.vec3()
        n[k // 2] = sign
        dist = -best - r
        pos = loc + n * (0.5 * (r - best))
    wxz = rot(bcos, bsin, wp.vec2(pos[0], pos[2]))
    nxz = rot(bcos, bsin, wp.vec2(n[0], n[2]))
    a = empty()
    b = wp.mat44()
    a, b = put(a, b, 0, dist, wp.vec3(bc[0] + wxz[0], bc[1] + pos[1], bc[2] + wxz[1]),
               wp.vec3(nxz[0], n[1], nxz[1]))
    return a, b, 1


@wp.func
def plane_box(pp: wp.vec3, pn: wp.vec3, bc: wp.vec3, bcos: float, bsin: float, s: wp.vec3):
    """planar.py's _plane_box: the box's two corners below its centre, at both y ends."""
    low0 = float(1e30)
    low1 = float(1e30)
    k0 = int(0)
    k1 = int(0)
    n2 = wp.vec2(pn[0], pn[2])
    for k in range(4):
        sx = float(2 * (k % 2) - 1)
        sz = float(2 * (k // 2) - 1)
        off = rot(bcos, bsin, wp.vec2(sx * s[0], sz * s[2]))
        low = wp.dot(off, n2)
        if low < low0:
            low1 = low0
            k1 = k0
            low0 = low
            k0 = k
        elif low < low1:
            low1 = low
            k1 = k
    a = empty()
    b = wp.mat44()
    centre = wp.dot(bc - pp, pn)
    for i in range(2):
        k = k0
        low = low0
        if i == 1:
            k = k1
            low = low1
        sx = float(2 * (k % 2) - 1)
        sz = float(2 * (k // 2) - 1)
        off = rot(bcos, bsin, wp.vec2(sx * s[0], sz * s[2]))
        dist = centre + low
        if low > 0.0:
            dist = NO_CONTACT
        for j in range(2):
            y = s[1] * float(2 * j - 1)
            corner = wp.vec3(bc[0] + off[0], bc[1] + y, bc[2] + off[1])
            a, b = put(a, b, 2 * i + j, dist, corner - pn * (0.5 * dist), pn)
    return a, b, 4


@wp.func
def box_pair(c1: wp.vec2, x1: wp.vec2, z1: wp.vec2, h1: wp.vec2, c2: wp.vec2, x2: wp.vec2, z2: wp.vec2,
             h2: wp.vec2):
    """planar.py's _pair: two rectangles (centres, axes, half sizes) -> (dist (2), points (2), the unit
    normal from box 1 to box 2)."""
    dc = c2 - c1
    best = int(0)
    best_overlap = float(1e30)
    along_best = float(0.0)
    for i in range(4):
        ax = x1
        if i == 1:
            ax = z1
        elif i == 2:
            ax = x2
        elif i == 3:
            ax = z2
        along = wp.dot(ax, dc)
        ov = (wp.abs(wp.dot(ax, x1)) * h1[0] + wp.abs(wp.dot(ax, z1)) * h1[1]
              + wp.abs(wp.dot(ax, x2)) * h2[0] + wp.abs(wp.dot(ax, z2)) * h2[1] - wp.abs(along))
        if ov < best_overlap:
            best_overlap = ov
            best = i
            along_best = along
    axis = x1
    if best == 1:
        axis = z1
    elif best == 2:
        axis = x2
    elif best == 3:
        axis = z2
    normal = axis
    if along_best < 0.0:
        normal = -axis
    # The reference box owns the axis; the other is the incident box.
    c_ref = c1
    xr = x1
    zr = z1
    hr = h1
    c_inc = c2
    xi = x2
    zi = z2
    hi = h2
    out = normal
    if best >= 2:
        c_ref = c2
        xr = x2
        zr = z2
        hr = h2
        c_inc = c1
        xi = x1
        zi = z1
        hi = h1
        out = -normal
    k = best % 2
    hk = hr[0]
    tangent = zr
    extent = hr[1]
    if k == 1:
        hk = hr[1]
        tangent = xr
        extent = hr[0]
    face = c_ref + out * hk
    fx = wp.dot(xi, out)
    fz = wp.dot(zi, out)
    centre = c_inc
    half = zi * hi[1]
    if wp.abs(fz) > wp.abs(fx):  # the first axis on a tie, as argmax
        centre = c_inc - zi * (wp.sign(fz) * hi[1])
        half = xi * hi[0]
    else:
        centre = c_inc - xi * (wp.sign(fx) * hi[0])
    p0 = centre - half
    p1 = centre + half
    u0 = wp.dot(tangent, p0 - face)
    du = wp.dot(tangent, p1 - p0)
    lo = float(0.0)
    hi_s = float(1.0)
    inside = bool(True)
    if wp.abs(du) > 1e-9:
        sa = (-extent - u0) / du
        sb = (extent - u0) / du
        lo = wp.max(wp.min(sa, sb), 0.0)
        hi_s = wp.min(wp.max(sa, sb), 1.0)
        inside = lo <= hi_s
    else:
        inside = wp.abs(u0) <= extent
    q0 = p0 + (p1 - p0) * lo
    q1 = p0 + (p1 - p0) * hi_s
    d0 = wp.dot(q0 - face, out)
    d1 = wp.dot(q1 - face, out)
    if not (inside and d0 < 0.0):
        d0 = NO_CONTACT
    if not (inside and d1 < 0.0):
        d1 = NO_CONTACT
    return d0, d1, q0 - out * (0.5 * d0), q1 - out * (0.5 * d1), normal


@wp.func
def box_box(c1: wp.vec3, cos1: float, sin1: float, s1: wp.vec3, c2: wp.vec3, cos2: float, sin2: float,
            s2: wp.vec3):
    """planar.py's _box_box: the 2-D points at both ends of the boxes' y overlap."""
    d0, d1, q0, q1, n = box_pair(
        wp.vec2(c1[0], c1[2]), rot(cos1, sin1, wp.vec2(1.0, 0.0)), rot(cos1, sin1, wp.vec2(0.0, 1.0)),
        wp.vec2(s1[0], s1[2]),
        wp.vec2(c2[0], c2[2]), rot(cos2, sin2, wp.vec2(1.0, 0.0)), rot(cos2, sin2, wp.vec2(0.0, 1.0)),
        wp.vec2(s2[0], s2[2]))
    y_lo = wp.max(c1[1] - s1[1], c2[1] - s2[1])
    y_hi = wp.min(c1[1] + s1[1], c2[1] + s2[1])
    if y_lo > y_hi:
        d0 = NO_CONTACT
        d1 = NO_CONTACT
    n3 = wp.vec3(n[0], 0.0, n[1])
    a = empty()
    b = wp.mat44()
    a, b = put(a, b, 0, d0, wp.vec3(q0[0], y_lo, q0[1]), n3)
    a, b = put(a, b, 1, d0, wp.vec3(q0[0], y_hi, q0[1]), n3)
    a, b = put(a, b, 2, d1, wp.vec3(q1[0], y_lo, q1[1]), n3)
    a, b = put(a, b, 3, d1, wp.vec3(q1[0], y_hi, q1[1]), n3)
    return a, b, 4


@wp.func
def sphere_rect(c: wp.vec2, r: float, s: wp.vec2):
    """planar.py's _sphere_rect: (dist, position, unit normal from the sphere to the box), box frame."""
    cl = wp.vec2(wp.clamp(c[0], -s[0], s[0]), wp.clamp(c[1], -s[1], s[1]))
    gap = wp.length(cl - c)
    if gap > 0.0:
        toward = (cl - c) / gap
        return gap - r, 0.5 * (cl + c + toward * r), toward
    best = float(1e30)
    k = int(0)
    for i in range(4):
        ax = i // 2
        f = wp.abs(s[ax] - c[ax])
        if i % 2 == 0:
            f = wp.abs(-s[ax] - c[ax])
        if f < best:
            best = f
            k = i
    inward = wp.vec2()
    inward[k // 2] = 1.0
    if k % 2 == 1:
        inward[k // 2] = -1.0
    return -best - r, c + inward * (0.5 * (r - best)), inward


@wp.func
def capsule_box(cc: wp.vec3, ccos: float, csin: float, r: float, half: float, bc: wp.vec3, bcos: float,
                bsin: float, s3: wp.vec3):
    """planar.py's _capsule_box: a capsule (geom 1) in the box's x-z plane, 2 contacts."""
    c = unrot(bcos, bsin, wp.vec2(cc[0] - bc[0], cc[2] - bc[2]))
    u = unrot(bcos, bsin, rot(ccos, csin, wp.vec2(0.0, 1.0)))
    h = u * half
    s = wp.vec2(s3[0], s3[2])
    # A piercing segment is first shifted out along the axis of least depth.
    best = int(0)
    depth_best = float(1e30)
    along_best = float(0.0)
    for i in range(3):
        ax = wp.vec2(1.0, 0.0)
        if i == 1:
            ax = wp.vec2(0.0, 1.0)
        elif i == 2:
            ax = wp.vec2(u[1], -u[0])
        along = wp.dot(ax, c)
        depth = wp.abs(ax[0]) * s[0] + wp.abs(ax[1]) * s[1] + half * wp.abs(wp.dot(ax, u)) - wp.abs(along)
        if depth < depth_best:
            depth_best = depth
            best = i
            along_best = along
    away = wp.vec2(1.0, 0.0)
    if best == 1:
        away = wp.vec2(0.0, 1.0)
    elif best == 2:
        away = wp.vec2(u[1], -u[0])
    if along_best < 0.0:
        away = -away
    shift = float(0.0)
    if depth_best > 0.0:
        shift = depth_best + r
    c = c + away * shift
    t1, t2, second = sphere_params(c, h, s)
    a = empty()
    b = wp.mat44()
    for k in range(2):
        t = t1
        keep = bool(True)
        if k == 1:
            t = t2
            keep = second
        d, p, n = sphere_rect(c + h * t, r, s)
        d = d - shift
        if not (keep and d <= 0.0):
            d = NO_CONTACT
        xz = wp.vec2(bc[0], bc[2]) + rot(bcos, bsin, p - away * (0.5 * shift))
        nw = rot(bcos, bsin, n)
        a, b = put(a, b, k, d, wp.vec3(xz[0], cc[1], xz[1]), wp.vec3(nw[0], 0.0, nw[1]))
    return a, b, 2


@wp.func
def sphere_params(c: wp.vec2, h: wp.vec2, s: wp.vec2):
    """planar.py's _sphere_params: where C MuJoCo puts its spheres on the segment c + t h, t in
    [-1, 1], beside a rectangle of half sizes s (t of the first, t of the second, whether a second)."""
    e0 = c - h
    e1 = c + h
    cl0 = wp.vec2(wp.clamp(e0[0], -s[0], s[0]), wp.clamp(e0[1], -s[1], s[1]))
    cl1 = wp.vec2(wp.clamp(e1[0], -s[0], s[0]), wp.clamp(e1[1], -s[1], s[1]))
    out0x = cl0[0] != e0[0]
    out0z = cl0[1] != e0[1]
    out1x = cl1[0] != e1[0]
    out1z = cl1[1] != e1[1]
    far = 2.0 * (wp.length(h) + s[0] + s[1])
    far = far * far
    dd0 = far
    if not (out0x and out0z):
        dd0 = wp.length_sq(cl0 - e0)
    dd1 = far
    if not (out1x and out1z):
        dd1 = wp.length_sq(cl1 - e1)
    end = int(0)
    if dd1 < dd0:
        end = 1
    e_end = e0
    d_end = dd0
    outx = out0x
    outz = out0z
    if end == 1:
        e_end = e1
        d_end = dd1
        outx = out1x
        outz = out1z
    face = int(0)
    if (not outx) and outz:
        face = 1
    over_face = outx or outz
    # The rectangle's corners (the box's edges along y), each against the segment's nearest point.
    hh = wp.dot(h, h)
    kbest = int(0)
    dbest = float(1e30)
    tbest = float(0.0)
    for k in range(4):
        corner = wp.vec2(float(2 * (k % 2) - 1) * s[0], float(2 * (k // 2) - 1) * s[1])
        t = wp.clamp(wp.dot(corner - c, h) / hh, -1.0, 1.0)
        d = wp.length_sq(corner - c - h * t)
        if d < dbest:
            dbest = d
            kbest = k
            tbest = t
    at_corner = dbest < d_end - 1e-15
    t1 = 2.0 * float(end) - 1.0
    if at_corner:
        t1 = tbest
    # Over a face: from that end toward the other, up to the first side line of the face crossed.
    toward = 1.0 - 2.0 * float(end)
    side = 1 - face
    cross = float(2.0)
    if h[side] != 0.0:
        ca = (s[side] - e_end[side]) / h[side] * toward
        cb = (-s[side] - e_end[side]) / h[side] * toward
        if ca > 0.0:
            cross = wp.min(cross, ca)
        if cb > 0.0:
            cross = wp.min(cross, cb)
    face_t2 = t1 + toward * wp.min(2.0, cross)
    # At a corner: a segment crossing it goes on over the face it runs most along, toward the box.
    cx = float(2 * (kbest % 2) - 1)
    cz = float(2 * (kbest // 2) - 1)
    flipx = (h[0] > 0.0) != (cx > 0.0)
    flipz = (h[1] > 0.0) != (cz > 0.0)
    crossing = flipx != flipz
    main = int(0)
    if wp.abs(h[1]) > wp.abs(h[0]):
        main = 1
    flip_main = flipx
    if main == 1:
        flip_main = flipz
    onward = float(-1.0)
    if flip_main:
        onward = 1.0
    run = wp.min(1.0 - onward * t1, 2.0 * s[main] / wp.abs(h[main]))
    corner_t2 = t1 + onward * run
    if at_corner:
        return t1, corner_t2, crossing
    return t1, face_t2, over_face
