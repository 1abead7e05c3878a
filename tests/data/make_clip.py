#!/usr/bin/env python3
"""Writes clip.gltf beside this script: a hand-made skinned prism (3-joint chain under a scaled, turned
and moved `Armature` group node) with two clips covering STEP, LINEAR and CUBICSPLINE samplers on
translation, rotation and scale, plus a channel on the non-joint `Armature` node (the importer leaves it
out with a warning). The second clip is named `swing`, the name of `convert --animate`'s synthetic clip.
Standard library only; run: python3 tests/data/make_clip.py"""
import base64, json, math, os, struct

def quat_axis(axis, angle):
    s = math.sin(angle / 2)
    n = math.sqrt(sum(a * a for a in axis))
    return [axis[0] / n * s, axis[1] / n * s, axis[2] / n * s, math.cos(angle / 2)]

def mat_mul(a, b):  # column-major 4x4 as lists of 16
    return [sum(a[k * 4 + r] * b[c * 4 + k] for k in range(4)) for c in range(4) for r in range(4)]

def trs(t=(0, 0, 0), r=(0, 0, 0, 1), s=(1, 1, 1)):
    x, y, z, w = r
    rot = [1 - 2 * (y * y + z * z), 2 * (x * y + z * w), 2 * (x * z - y * w),
           2 * (x * y - z * w), 1 - 2 * (x * x + z * z), 2 * (y * z + x * w),
           2 * (x * z + y * w), 2 * (y * z - x * w), 1 - 2 * (x * x + y * y)]
    m = [0.0] * 16
    for c in range(3):
        for r_ in range(3):
            m[c * 4 + r_] = rot[c * 3 + r_] * s[c]
    m[12], m[13], m[14], m[15] = t[0], t[1], t[2], 1.0
    return m

def inverse_similarity(m):  # inverse of uniform-scale rotation + translation
    s2 = sum(m[k] * m[k] for k in range(3))
    rt = [m[c * 4 + r] / s2 for r in range(3) for c in range(3)]  # transposed / s^2, column-major
    inv = [0.0] * 16
    for c in range(3):
        for r in range(3):
            inv[c * 4 + r] = rt[c * 3 + r]
    for r in range(3):
        inv[12 + r] = -sum(inv[c * 4 + r] * m[12 + c] for c in range(3))
    inv[15] = 1.0
    return inv

buf = bytearray()
views, accessors = [], []

def add(values, fmt, kind, count, target=None, minmax=None):
    while len(buf) % 4:
        buf.append(0)
    data = struct.pack("<%d%s" % (len(values), fmt), *values)
    view = {"buffer": 0, "byteOffset": len(buf), "byteLength": len(data)}
    if target:
        view["target"] = target
    buf.extend(data)
    views.append(view)
    acc = {"bufferView": len(views) - 1, "componentType": 5126 if fmt == "f" else 5123, "count": count, "type": kind}
    if minmax:
        acc["min"], acc["max"] = minmax
    accessors.append(acc)
    return len(accessors) - 1

# Prism along +Y: rings of 3 vertices at y = 0, 1, 2, 3.
positions, joints, weights = [], [], []
for ring in range(4):
    for k in range(3):
        a = 2 * math.pi * k / 3
        positions += [0.3 * math.cos(a), float(ring), 0.3 * math.sin(a)]
        j = min(ring, 2)
        if ring == 1:
            joints += [0, 1, 0, 0]; weights += [0.5, 0.5, 0, 0]
        else:
            joints += [j, 0, 0, 0]; weights += [1, 0, 0, 0]
tris = []
for ring in range(3):
    for k in range(3):
        a, b = ring * 3 + k, ring * 3 + (k + 1) % 3
        tris += [a, a + 3, b, b, a + 3, b + 3]
tris += [0, 1, 2, 9, 11, 10]
xs = [positions[i::3] for i in range(3)]
pos = add(positions, "f", "VEC3", 12, 34962, ([min(x) for x in xs], [max(x) for x in xs]))
jnt = add(joints, "H", "VEC4", 12, 34962)
wgt = add(weights, "f", "VEC4", 12, 34962)
idx = add(tris, "H", "SCALAR", len(tris), 34963)

armature = dict(translation=[0.5, 0.0, -0.25], rotation=quat_axis((0, 1, 0), math.radians(30)), scale=[2.0, 2.0, 2.0])
locals_ = [dict(), dict(translation=[0.0, 1.0, 0.0], rotation=quat_axis((0, 0, 1), 0.2)), dict(translation=[0.0, 1.0, 0.0])]
glob = trs(armature["translation"], armature["rotation"], armature["scale"])
ibms = []
for l in locals_:
    glob = mat_mul(glob, trs(l.get("translation", (0, 0, 0)), l.get("rotation", (0, 0, 0, 1))))
    ibms += inverse_similarity(glob)
ibm = add(ibms, "f", "MAT4", 3)

def sampler(times, values, kind, interpolation):
    width = 4 if kind == "VEC4" else 3
    t = add(times, "f", "SCALAR", len(times), minmax=([times[0]], [times[-1]]))
    o = add(values, "f", kind, len(values) // width)
    return {"input": t, "output": o, "interpolation": interpolation}

q = lambda axis, angle: quat_axis(axis, angle)
samplers, channels = [], []
def channel(node, path, s):
    channels.append({"sampler": len(samplers), "target": {"node": node, "path": path}})
    samplers.append(s)
channel(2, "translation", sampler([0, 0.5, 1], [0, 0, 0, 0.1, 0.2, 0, 0, 0, 0.1], "VEC3", "LINEAR"))
channel(2, "rotation", sampler([0, 0.5, 1], q((0, 1, 0), 0) + q((0, 1, 0), 0.5) + q((1, 0, 0), 0.3), "VEC4", "LINEAR"))
channel(3, "rotation", sampler([0, 0.25, 0.75], q((0, 0, 1), 0.2) + q((0, 0, 1), -0.4) + q((1, 1, 0), 0.7), "VEC4", "STEP"))
channel(3, "scale", sampler([0, 1], [1, 1, 1, 1.5, 0.5, 1.0], "VEC3", "LINEAR"))
cubic_rot = []
for angle in (0.0, 0.6, -0.3):
    cubic_rot += [0.1, 0, 0, 0] + q((0, 0, 1), angle) + [0, 0.05, 0, 0]
channel(4, "rotation", sampler([0, 0.5, 1], cubic_rot, "VEC4", "CUBICSPLINE"))
channel(4, "translation", sampler([0, 0.5, 1], [0, 0.2, 0, 0, 1, 0, 0, 0, 0.3, 0.1, 0, 0, 0, 1.2, 0.1, 0, 0, 0, 0, 0, 0, 0.2, 0.8, 0, 0, -0.1, 0], "VEC3", "CUBICSPLINE"))
channel(4, "scale", sampler([0, 0.5], [1, 1, 1, 2, 2, 2], "VEC3", "STEP"))
channel(1, "translation", sampler([0, 1], [0.5, 0, -0.25, 0.5, 0.3, -0.25], "VEC3", "LINEAR"))
first = {"name": "handmade", "samplers": samplers, "channels": channels}
samplers, channels = [], []
channel(3, "rotation", sampler([0, 1, 2], q((0, 0, 1), 0.2) + q((0, 0, 1), 0.9) + q((0, 0, 1), 0.2), "VEC4", "LINEAR"))
second = {"name": "swing", "samplers": samplers, "channels": channels}

names = ["base", "mid", "tip"]
nodes = [{"name": "prism", "mesh": 0, "skin": 0}, dict(name="Armature", children=[2], **armature)]
for k, l in enumerate(locals_):
    node = dict(name=names[k], **l)
    if k < 2:
        node["children"] = [3 + k]
    nodes.append(node)
gltf = {
    "asset": {"version": "2.0", "generator": "tests/data/make_clip.py"},
    "scene": 0,
    "scenes": [{"nodes": [0, 1]}],
    "nodes": nodes,
    "meshes": [{"primitives": [{"attributes": {"POSITION": pos, "JOINTS_0": jnt, "WEIGHTS_0": wgt}, "indices": idx}]}],
    "skins": [{"joints": [2, 3, 4], "inverseBindMatrices": ibm, "skeleton": 1}],
    "animations": [first, second],
    "accessors": accessors,
    "bufferViews": views,
    "buffers": [{"byteLength": len(buf), "uri": "data:application/octet-stream;base64," + base64.b64encode(bytes(buf)).decode()}],
}
out = os.path.join(os.path.dirname(os.path.abspath(__file__)), "clip.gltf")
with open(out, "w") as f:
    json.dump(gltf, f, indent=1)
    f.write("\n")
