"""Measures of a proxy body (``rig.build_rig(..., proxy_mesh=True)``): the tests' and ``benchmarks/proxy_body.py``'s.

Everything is read from the mesh as Blender evaluates it (the Armature modifier applied), not from the
add-on's own tables: its shells (connected pieces), the widths where a plane cuts it, its vertex groups.
"""

from __future__ import annotations

import numpy as np


def evaluated_vertices(obj) -> np.ndarray:
    """World vertices (n, 3) of a mesh object as the depsgraph evaluates it."""
    import bpy

    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    mesh = ev.to_mesh()
    co = np.zeros(len(mesh.vertices) * 3)
    mesh.vertices.foreach_get("co", co)
    ev.to_mesh_clear()
    mw = np.array(ev.matrix_world)
    return co.reshape(-1, 3) @ mw[:3, :3].T + mw[:3, 3]


def mesh_edges(obj) -> np.ndarray:
    """(m, 2) vertex indices of the mesh's edges."""
    edges = np.zeros(len(obj.data.edges) * 2, dtype=np.int64)
    obj.data.edges.foreach_get("vertices", edges)
    return edges.reshape(-1, 2)


def shell_labels(obj) -> np.ndarray:
    """A label per vertex: vertices joined by edges share one (the mesh's connected pieces), 0..k-1."""
    parent = np.arange(len(obj.data.vertices))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for a, b in mesh_edges(obj):
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[ra] = rb
    roots = np.array([find(i) for i in range(len(parent))])
    return np.unique(roots, return_inverse=True)[1]


def section_width(verts: np.ndarray, edges: np.ndarray, labels: np.ndarray, a: np.ndarray, b: np.ndarray,
                  across: np.ndarray) -> float:  # fmt: skip
    """The body's width along ``across`` through the middle of a->b: where the plane there, perpendicular to
    a->b, cuts the mesh's edges, the extent of the cut points of the shell whose cut surrounds that middle
    (the widest, should several)."""
    mid, d = 0.5 * (a + b), (b - a) / np.linalg.norm(b - a)
    other = np.cross(d, across)
    h = (verts - mid) @ d
    ha, hb = h[edges[:, 0]], h[edges[:, 1]]
    cut = ha * hb < 0
    w = (ha[cut] / (ha[cut] - hb[cut]))[:, None]
    pts = verts[edges[cut, 0]] * (1 - w) + verts[edges[cut, 1]] * w - mid
    shell = labels[edges[cut, 0]]
    widths = []
    for k in np.unique(shell):
        x, y = pts[shell == k] @ across, pts[shell == k] @ other
        if x.min() < 0 < x.max() and y.min() < 0 < y.max():
            widths.append(float(x.max() - x.min()))
    if not widths:
        raise ValueError("no shell's cross-section surrounds the segment's middle")
    return max(widths)


def measures(arm, body) -> dict[str, float]:
    """Stature, head height, widths (m) of ``body`` in its current evaluated pose, on ``arm``'s rest joints.

    The head is the topmost shell; the torso's width is across the waist (the middle of spine1->spine2) and
    the hips (at the pelvis joint), sideways; a limb's across its bone's middle (thigh, shin: sideways;
    upper arm, forearm: vertically, the T-pose's arms being sideways).
    """
    verts = evaluated_vertices(body)
    edges, labels = mesh_edges(body), shell_labels(body)
    mw = np.array(arm.matrix_world)
    j = {b.name: mw[:3, :3] @ np.array(b.head_local) + mw[:3, 3] for b in arm.data.bones}
    x, z = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])

    def width(a: str | np.ndarray, b: str | np.ndarray, across: np.ndarray) -> float:
        pa, pb = (j[a] if isinstance(a, str) else a), (j[b] if isinstance(b, str) else b)
        return section_width(verts, edges, labels, pa, pb, across)

    head = verts[labels == labels[int(np.argmax(verts[:, 2]))]]
    dz = np.array([0.0, 0.0, 0.01])
    return {
        "stature": float(verts[:, 2].max() - verts[:, 2].min()),
        "head_height": float(head[:, 2].max() - head[:, 2].min()),
        "head_bottom_over_neck_joint": float(head[:, 2].min() - j["neck"][2]),
        "hip_width": width(j["pelvis"] - dz, j["pelvis"] + dz, x),
        "waist_width": width("spine1", "spine2", x),
        "thigh_width": width("L_hip", "L_knee", x),
        "shin_width": width("L_knee", "L_ankle", x),
        "upper_arm_width": width("L_shoulder", "L_elbow", z),
        "forearm_width": width("L_elbow", "L_wrist", z),
    }
