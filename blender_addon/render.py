"""Render motions to PNG frames with Workbench: the captioner's input (issue 8, the paper's WMC stage).

A clip becomes ``frames`` (default 8) square PNGs (default 224 px) at frames sampled evenly over it:
a body of capsules (a cylinder per bone, a sphere per joint, a head) built as three meshes whose
vertices are placed from the joints of each sampled frame (BLENDER.md §8: no engine draws
armatures), coloured centre grey / left blue / right orange so that left and right can be told
apart; a checker floor aligned to the world's metres (so translation shows even though the camera
follows the body); Workbench's fixed studio light with shadows; a camera at a fixed distance and
height from the pelvis, from a fixed world direction (front-left of the first frame's facing), so
turning shows. Everything is a function of the joints and the settings: the same clip gives the same
pixels.

Batch over a dataset in HumanML3D layout (joints from ``new_joints/``)::

    python -m blender_addon.render DATASET --out FRAMES [--frames 8] [--size 224] [--split all]
    python -m blender_addon.render MOTION.npy --out FOLDER      # one (T, 22, 3) joints file

``FRAMES/<clip_id>/frame_00.png ...`` plus ``frames.json`` (the source frame of each PNG); each clip
folder is written to a temporary sibling and renamed, so an interrupted run resumes by skipping the
clips already there. ``FRAMES/render.json`` records the settings; a resume with other settings is an
error. Workbench needs libEGL and a Mesa (or vendor) EGL driver; without them Blender aborts the
process, so :func:`check_egl` looks first and raises one line.

``bpy`` is imported only when a scene is built, so the geometry and the checks run without it.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import json
import math
import os
import shutil
import sys
import tempfile
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from mdd_core.skeleton import SMPL22_JOINT_NAMES, T2M

__all__ = [
    "RenderSettings", "RenderUnavailableError", "check_egl", "sample_frames", "body_vertices", "body_faces",
    "camera_matrix", "FrameRenderer", "render_joints", "render_dataset", "main",
]  # fmt: skip

RENDER_FORMAT = 1  # bump when the picture changes, so old frame folders are not mixed with new ones
ENGINE = "BLENDER_WORKBENCH"
PARENTS = T2M.parents
NUM_JOINTS = len(SMPL22_JOINT_NAMES)
HEAD = SMPL22_JOINT_NAMES.index("head")
NECK = SMPL22_JOINT_NAMES.index("neck")

# Capsule radii in metres: bones by their child joint, spheres by joint (an average adult).
_BONE_RADIUS = {
    "L_hip": 0.075, "R_hip": 0.075, "spine1": 0.10, "L_knee": 0.07, "R_knee": 0.07, "spine2": 0.105,
    "L_ankle": 0.05, "R_ankle": 0.05, "spine3": 0.11, "L_foot": 0.04, "R_foot": 0.04, "neck": 0.05,
    "L_collar": 0.055, "R_collar": 0.055, "head": 0.045, "L_shoulder": 0.055, "R_shoulder": 0.055,
    "L_elbow": 0.045, "R_elbow": 0.045, "L_wrist": 0.035, "R_wrist": 0.035,
}  # fmt: skip
_HEAD_RADIUS, _HEAD_LIFT = 0.1, 0.07  # the head sphere sits a little above the head joint
COLOURS = {"centre": (0.55, 0.55, 0.55), "left": (0.15, 0.35, 0.85), "right": (0.9, 0.45, 0.1)}
FLOOR_COLOURS = ((0.8, 0.8, 0.8), (0.45, 0.45, 0.45))
BACKGROUND = (0.35, 0.45, 0.6)
_CYL_SIDES, _SPH_RINGS, _SPH_SEGMENTS = 10, 5, 10
_FLOOR_MARGIN = 30  # metres of floor beyond the pelvis' path in every direction


class RenderUnavailableError(RuntimeError):
    """Workbench cannot render here (no libEGL / EGL driver, or no ``bpy``)."""


@dataclass(frozen=True)
class RenderSettings:
    frames: int = 8  # PNGs per clip, sampled evenly over it
    size: int = 224  # square, pixels
    distance: float = 3.5  # camera to pelvis, horizontal, metres
    height: float = 1.4  # camera height above the floor, metres
    target_height: float = 0.9  # the camera looks at the pelvis' (x, y) at this height
    azimuth_deg: float = 30.0  # camera direction from the first frame's front, toward the body's left
    lens_mm: float = 45.0  # 36 mm sensor: about 2.8 m of height in view at 3.5 m
    antialias: str = "FXAA"  # Workbench render_aa: FXAA costs ~1/5 of "8" (8 samples) on llvmpipe

    def __post_init__(self) -> None:
        if self.frames < 1:
            raise ValueError(f"frames: at least 1, got {self.frames}")
        if not 16 <= self.size <= 4096:
            raise ValueError(f"size: 16..4096 pixels, got {self.size}")
        if self.distance <= 0 or self.lens_mm <= 0:
            raise ValueError("distance and lens_mm must be positive")

    def record(self) -> dict:
        return {"format": RENDER_FORMAT, "engine": ENGINE, **asdict(self)}


# -- checks ------------------------------------------------------------------------------------------


def check_egl() -> None:
    """Raise :class:`RenderUnavailableError` unless libEGL and an EGL driver load (BLENDER.md §1, §8).

    Blender aborts the whole process (SIGABRT) when Workbench finds no libEGL, which Python cannot
    catch; loading the same libraries first turns that into one readable line.
    """
    try:
        ctypes.CDLL("libEGL.so.1")
    except OSError as exc:
        raise RenderUnavailableError(
            f"libEGL.so.1 cannot be loaded ({exc}); Workbench rendering needs it: "
            "apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri"
        ) from None
    for vendor in ("libEGL_mesa.so.0", "libEGL_nvidia.so.0"):
        try:
            ctypes.CDLL(vendor)
            return
        except OSError:
            continue
    raise RenderUnavailableError(
        "libEGL.so.1 loads but no EGL driver does (libEGL_mesa.so.0 or libEGL_nvidia.so.0); "
        "apt-get install libegl-mesa0 libgl1-mesa-dri"
    )


def check_joints(joints: object, name: str = "joints") -> np.ndarray:
    arr = np.asarray(joints, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] != (NUM_JOINTS, 3) or len(arr) < 1:
        raise ValueError(f"{name}: expected (T, {NUM_JOINTS}, 3) SMPL-22 joints, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name}: joints hold NaN or infinite values")
    return arr


def sample_frames(num_frames: int, count: int) -> np.ndarray:
    """``count`` frame indices spread evenly from the first to the last frame (repeats if the clip is short)."""
    if num_frames < 1 or count < 1:
        raise ValueError(f"sample_frames: needs num_frames >= 1 and count >= 1, got {num_frames}, {count}")
    return np.rint(np.linspace(0, num_frames - 1, count)).astype(np.int64)


# -- geometry (numpy) ----------------------------------------------------------------------------------


def to_blender(p: np.ndarray) -> np.ndarray:
    """HumanML3D's Y-up (x, y, z) -> Blender's Z-up (x, -z, y) (BLENDER.md §3)."""
    return np.stack([p[..., 0], -p[..., 2], p[..., 1]], axis=-1)


def _group_of(joint: int) -> str:
    name = SMPL22_JOINT_NAMES[joint]
    return "left" if name.startswith("L_") else "right" if name.startswith("R_") else "centre"


def _cylinder_template(sides: int) -> tuple[np.ndarray, list[tuple[int, ...]]]:
    """Unit open cylinder along +axis: (2*sides, 3) rows of (cos, sin, t) and its quads."""
    a = 2 * np.pi * np.arange(sides) / sides
    ring = np.stack([np.cos(a), np.sin(a)], axis=1)
    verts = np.concatenate([np.c_[ring, np.zeros(sides)], np.c_[ring, np.ones(sides)]])
    faces = [(i, (i + 1) % sides, sides + (i + 1) % sides, sides + i) for i in range(sides)]
    return verts, faces


def _sphere_template(rings: int, segments: int) -> tuple[np.ndarray, list[tuple[int, ...]]]:
    """Unit UV sphere: two poles and ``rings - 1`` latitude rings; triangles at the poles, quads between."""
    verts = [(0.0, 0.0, 1.0)]
    for r in range(1, rings):
        theta = np.pi * r / rings
        for s in range(segments):
            phi = 2 * np.pi * s / segments
            verts.append((np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)))
    verts.append((0.0, 0.0, -1.0))
    bottom = len(verts) - 1

    def ring(r: int, s: int) -> int:
        return 1 + (r - 1) * segments + s % segments

    faces: list[tuple[int, ...]] = [(0, ring(1, s), ring(1, s + 1)) for s in range(segments)]
    for r in range(1, rings - 1):
        faces += [(ring(r, s), ring(r + 1, s), ring(r + 1, s + 1), ring(r, s + 1)) for s in range(segments)]
    faces += [(bottom, ring(rings - 1, s + 1), ring(rings - 1, s)) for s in range(segments)]
    return np.asarray(verts), faces


_CYL, _CYL_FACES = _cylinder_template(_CYL_SIDES)
_SPH, _SPH_FACES = _sphere_template(_SPH_RINGS, _SPH_SEGMENTS)


@dataclass(frozen=True)
class _Part:
    kind: str  # "bone", "joint" or "head"
    joint: int  # the bone's child joint, or the sphere's joint
    radius: float


def _parts() -> dict[str, list[_Part]]:
    parts: dict[str, list[_Part]] = {g: [] for g in COLOURS}
    for j in range(NUM_JOINTS):
        name = SMPL22_JOINT_NAMES[j]
        if PARENTS[j] >= 0:
            parts[_group_of(j)].append(_Part("bone", j, _BONE_RADIUS[name]))
        if j != HEAD:
            sphere = max([_BONE_RADIUS.get(name, 0.0)] + [_BONE_RADIUS[SMPL22_JOINT_NAMES[c]]
                                                          for c in np.flatnonzero(PARENTS == j)])
            parts[_group_of(j)].append(_Part("joint", j, sphere))
    parts["centre"].append(_Part("head", HEAD, _HEAD_RADIUS))
    return parts


PARTS = _parts()


def body_faces(group: str) -> list[tuple[int, ...]]:
    """The faces of one colour group's mesh (fixed: only vertices move from frame to frame)."""
    faces, offset = [], 0
    for part in PARTS[group]:
        tmpl, tfaces = (_CYL, _CYL_FACES) if part.kind == "bone" else (_SPH, _SPH_FACES)
        faces += [tuple(offset + i for i in f) for f in tfaces]
        offset += len(tmpl)
    return faces


def _frame_axes(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors perpendicular to the unit vector ``d`` (a stable choice per direction)."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(d[2]) > 0.9 else np.array([0.0, 0.0, 1.0])
    u = np.cross(d, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(d, u)


def body_vertices(joints_b: np.ndarray, group: str) -> np.ndarray:
    """Vertices (N, 3) of one colour group's mesh for one pose (22, 3) in Blender axes."""
    out = []
    for part in PARTS[group]:
        p = joints_b[part.joint]
        if part.kind == "bone":
            a = joints_b[PARENTS[part.joint]]
            axis = p - a
            length = float(np.linalg.norm(axis))
            d = axis / length if length > 1e-9 else np.array([0.0, 0.0, 1.0])
            u, v = _frame_axes(d)
            out.append(a + part.radius * (_CYL[:, :1] * u + _CYL[:, 1:2] * v) + _CYL[:, 2:3] * (length * d))
        else:
            if part.kind == "head":
                up = joints_b[HEAD] - joints_b[NECK]
                n = float(np.linalg.norm(up))
                p = p + (_HEAD_LIFT * up / n if n > 1e-9 else 0.0)
            out.append(p + part.radius * _SPH)
    return np.concatenate(out)


def floor_tiles(path_xy: np.ndarray) -> tuple[list[np.ndarray], list[list[tuple[int, ...]]]]:
    """Two meshes (light and dark 1 m tiles, world-aligned) covering the pelvis path plus a margin."""
    lo = np.floor(path_xy.min(axis=0)).astype(int) - _FLOOR_MARGIN
    hi = np.ceil(path_xy.max(axis=0)).astype(int) + _FLOOR_MARGIN
    verts: list[list[tuple[float, float, float]]] = [[], []]
    faces: list[list[tuple[int, ...]]] = [[], []]
    for x in range(int(lo[0]), int(hi[0])):
        for y in range(int(lo[1]), int(hi[1])):
            k = (x + y) % 2
            n = len(verts[k])
            verts[k] += [(x, y, 0.0), (x + 1, y, 0.0), (x + 1, y + 1, 0.0), (x, y + 1, 0.0)]
            faces[k].append((n, n + 1, n + 2, n + 3))
    return [np.asarray(v, dtype=np.float64) for v in verts], faces


def camera_matrix(pelvis_b: np.ndarray, forward_b: np.ndarray, s: RenderSettings) -> np.ndarray:
    """4x4 world matrix of a camera at ``s.distance``/``s.height`` from the pelvis, looking at it.

    ``forward_b`` is the (horizontal) direction the body faced on the first frame; the camera sits
    ``azimuth_deg`` from it toward the body's left, and keeps that world direction for the whole clip.
    """
    f = np.array([forward_b[0], forward_b[1], 0.0])
    f = f / np.linalg.norm(f) if np.linalg.norm(f) > 1e-9 else np.array([0.0, -1.0, 0.0])
    a = math.radians(s.azimuth_deg)
    left = np.array([-f[1], f[0], 0.0])  # f turned +90° about Z: a body facing -Y has its left at +X
    direction = math.cos(a) * f + math.sin(a) * left
    target = np.array([pelvis_b[0], pelvis_b[1], s.target_height])
    eye = np.array([pelvis_b[0], pelvis_b[1], s.height]) + s.distance * direction
    z = eye - target
    z /= np.linalg.norm(z)  # the camera looks along its local -Z
    x = np.cross(np.array([0.0, 0.0, 1.0]), z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, z, eye
    return m


def facing(joints_b: np.ndarray) -> np.ndarray:
    """The horizontal direction the body faces on a pose (Blender axes), from hips and shoulders."""
    names = SMPL22_JOINT_NAMES
    across = (joints_b[names.index("L_hip")] - joints_b[names.index("R_hip")]
              + joints_b[names.index("L_shoulder")] - joints_b[names.index("R_shoulder")])
    # left = +X when facing -Y, so facing = left rotated by -90 degrees about Z: (lx, ly) -> (ly, -lx)
    return np.array([across[1], -across[0], 0.0])


# -- Blender ---------------------------------------------------------------------------------------------


def _import_bpy():  # noqa: ANN202 - the bpy module
    try:
        import bpy
    except ImportError as exc:
        raise RenderUnavailableError(f"rendering needs Blender's bpy module ({exc}); pip install bpy==5.0.1") from None
    return bpy


@contextlib.contextmanager
def _quiet_stdout() -> Iterator[None]:
    """Blender prints a 'Saved: ...' line per still on the C-level stdout; keep progress bars readable."""
    try:
        sys.stdout.flush()
        saved = os.dup(1)
    except (OSError, ValueError):  # no real stdout (e.g. captured): nothing to silence
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


class FrameRenderer:
    """A private scene (its own objects, world and camera) that renders poses; removed on :meth:`close`.

    The user's scenes are left alone, so the renderer also works inside a Blender session.
    """

    def __init__(self, settings: RenderSettings | None = None) -> None:
        self.settings = settings or RenderSettings()
        check_egl()
        self.bpy = bpy = _import_bpy()
        s = self.settings
        self.scene = sc = bpy.data.scenes.new("mdd_render")
        self._ids: list[tuple[object, object]] = []  # (collection, datablock) to remove on close
        sc.render.engine = ENGINE
        sc.render.resolution_x = sc.render.resolution_y = s.size
        sc.render.resolution_percentage = 100
        sc.render.image_settings.file_format = "PNG"
        sc.render.image_settings.color_mode = "RGB"
        sc.render.image_settings.compression = 15
        sc.render.film_transparent = False
        for prop in sc.render.bl_rna.properties:  # no date or render time in the PNGs: same clip, same bytes
            if prop.identifier.startswith("use_stamp"):
                setattr(sc.render, prop.identifier, False)
        sc.view_settings.view_transform = "Standard"  # plain colours, no filmic curve
        sc.display.render_aa = s.antialias
        shading = sc.display.shading
        shading.light = "STUDIO"
        shading.color_type = "OBJECT"
        shading.show_shadows = True
        shading.show_cavity = False
        sc.display.light_direction = (0.4, 0.3, 0.85)
        world = self._keep(bpy.data.worlds, bpy.data.worlds.new("mdd_render"))
        world.color = BACKGROUND
        sc.world = world
        cam = self._keep(bpy.data.cameras, bpy.data.cameras.new("mdd_render_camera"))
        cam.lens = s.lens_mm
        cam.clip_end = 200.0
        self.camera = self._object("mdd_render_camera", cam)
        sc.camera = self.camera
        self.body = {}
        for group, colour in COLOURS.items():
            n = sum(len(_CYL) if p.kind == "bone" else len(_SPH) for p in PARTS[group])
            mesh = self._mesh(f"mdd_body_{group}", np.zeros((n, 3)), body_faces(group), smooth=True)
            obj = self._object(f"mdd_body_{group}", mesh)
            obj.color = (*colour, 1.0)
            self.body[group] = obj
        self.floor: list[object] = []

    def _keep(self, collection: object, block: object) -> object:
        self._ids.append((collection, block))
        return block

    def _mesh(self, name: str, verts: np.ndarray, faces: list[tuple[int, ...]], smooth: bool = False) -> object:
        mesh = self._keep(self.bpy.data.meshes, self.bpy.data.meshes.new(name))
        mesh.from_pydata(verts.tolist(), [], faces)
        if smooth:
            mesh.shade_smooth()
        mesh.update()
        return mesh

    def _object(self, name: str, data: object) -> object:
        obj = self._keep(self.bpy.data.objects, self.bpy.data.objects.new(name, data))
        self.scene.collection.objects.link(obj)
        return obj

    def _clear_floor(self) -> None:
        for obj in self.floor:
            mesh = obj.data
            self.bpy.data.objects.remove(obj)
            self.bpy.data.meshes.remove(mesh)
        self.floor = []

    def _set_floor(self, path_xy: np.ndarray) -> None:
        """A floor for this clip's path (its extent depends on the clip; it is not kept in ``_ids``)."""
        self._clear_floor()
        bpy = self.bpy
        for k, (verts, faces) in enumerate(zip(*floor_tiles(path_xy), strict=True)):
            mesh = bpy.data.meshes.new(f"mdd_floor_{k}")
            mesh.from_pydata(verts.tolist(), [], faces)
            mesh.update()
            obj = bpy.data.objects.new(f"mdd_floor_{k}", mesh)
            self.floor.append(obj)
            self.scene.collection.objects.link(obj)
            obj.color = (*FLOOR_COLOURS[k], 1.0)

    def render(self, joints: object, out_dir: str | os.PathLike) -> list[Path]:
        """Render ``settings.frames`` PNGs of a (T, 22, 3) Y-up motion into ``out_dir`` (written atomically)."""
        from mathutils import Matrix

        s = self.settings
        j = to_blender(check_joints(joints))
        picks = sample_frames(len(j), s.frames)
        self._set_floor(j[:, 0, :2])
        forward = facing(j[0])
        out_dir = Path(out_dir)
        out_dir.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.tmp-", dir=out_dir.parent))
        try:
            paths = []
            for k, f in enumerate(picks):
                for group, obj in self.body.items():
                    obj.data.vertices.foreach_set("co", body_vertices(j[f], group).astype(np.float32).ravel())
                    obj.data.update()
                self.camera.matrix_world = Matrix(camera_matrix(j[f, 0], forward, s).tolist())
                name = f"frame_{k:02d}.png"
                self.scene.render.filepath = str(tmp / name)
                with _quiet_stdout():
                    self.bpy.ops.render.render(write_still=True, scene=self.scene.name)
                if not (tmp / name).is_file():
                    raise RuntimeError(f"{out_dir}: Blender wrote no {name}")
                paths.append(out_dir / name)
            meta = {"source_frames": [int(f) for f in picks], "num_frames": int(len(j)), **s.record()}
            (tmp / "frames.json").write_text(json.dumps(meta, indent=1) + "\n", encoding="utf-8")
            mask = os.umask(0)
            os.umask(mask)
            os.chmod(tmp, 0o777 & ~mask)  # mkdtemp makes a private 0700 folder
            if out_dir.exists():
                shutil.rmtree(out_dir)
            os.replace(tmp, out_dir)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return paths

    def close(self) -> None:
        bpy = self.bpy
        self._clear_floor()
        if self.scene is not None and self.scene.name in bpy.data.scenes:
            bpy.data.scenes.remove(self.scene)
        self.scene = None
        for collection, block in reversed(self._ids):
            with contextlib.suppress(ReferenceError, RuntimeError):
                if block.name in collection:
                    collection.remove(block)
        self._ids = []

    def __enter__(self) -> FrameRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def render_joints(joints: object, out_dir: str | os.PathLike, settings: RenderSettings | None = None) -> list[Path]:
    """Render one motion (T, 22, 3) to ``out_dir/frame_XX.png`` (+ ``frames.json``)."""
    with FrameRenderer(settings) as renderer:
        return renderer.render(joints, out_dir)


# -- datasets ----------------------------------------------------------------------------------------------


def dataset_clips(dataset: Path, split: str = "all") -> list[str]:
    """Clip ids of a HumanML3D-layout folder: one split file, or every split ("all")."""
    if not (dataset / "new_joints").is_dir() and not (dataset / "new_joint_vecs").is_dir():
        raise FileNotFoundError(f"{dataset}: not a HumanML3D-layout dataset (no new_joints/ folder)")
    names = ["train.txt", "val.txt", "test.txt"] if split == "all" else [f"{split}.txt"]
    if split == "all" and (dataset / "all.txt").is_file():
        names = ["all.txt"]
    ids: list[str] = []
    for name in names:
        path = dataset / name
        if not path.is_file():
            if split != "all":
                raise FileNotFoundError(f"{path}: split file not found")
            continue
        ids += [line.strip() for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]
    if not ids:
        raise FileNotFoundError(f"{dataset}: no clip ids (no split files)")
    return list(dict.fromkeys(ids))


def load_clip_joints(dataset: Path, clip_id: str) -> np.ndarray:
    """A clip's joints: ``new_joints/<id>.npy``, or recovered from ``new_joint_vecs`` when absent."""
    path = dataset / "new_joints" / f"{clip_id}.npy"
    if path.is_file():
        return check_joints(np.load(path, allow_pickle=False), name=str(path))
    vecs = dataset / "new_joint_vecs" / f"{clip_id}.npy"
    if not vecs.is_file():
        raise FileNotFoundError(f"{path}: joints file not found (nor {vecs.name} in new_joint_vecs/)")
    from mdd_core.representation import features_to_joints  # needs scipy: the project's Python only

    return check_joints(features_to_joints(np.load(vecs, allow_pickle=False)), name=str(vecs))


def is_rendered(folder: Path, settings: RenderSettings) -> bool:
    return (folder / "frames.json").is_file() and all(
        (folder / f"frame_{k:02d}.png").is_file() for k in range(settings.frames)
    )


def _check_settings(out: Path, settings: RenderSettings, dataset: Path) -> None:
    record = out / "render.json"
    want = {**settings.record(), "dataset": str(dataset.resolve())}
    if record.is_file():
        have = json.loads(record.read_text(encoding="utf-8"))
        changed = sorted(k for k in want if k != "dataset" and have.get(k) != want[k])
        if changed:
            raise ValueError(f"--out {out}: rendered with other settings ({', '.join(changed)}); "
                             "choose another folder or the same settings")
        return
    out.mkdir(parents=True, exist_ok=True)
    tmp = record.with_name(".render.json.tmp")
    tmp.write_text(json.dumps(want, indent=1) + "\n", encoding="utf-8")
    os.replace(tmp, record)


def render_dataset(
    dataset: str | os.PathLike,
    out: str | os.PathLike,
    settings: RenderSettings | None = None,
    *,
    split: str = "all",
    limit: int | None = None,
    only: Sequence[str] | None = None,
    progress: bool = True,
    report: Callable[[str], object] = print,
) -> dict:
    """Render every clip of ``dataset`` (or the first ``limit``; or those of ``only`` among them) to
    ``out/<clip_id>/``, skipping those done.

    Returns ``{"rendered", "skipped", "failed": {clip_id: reason}}``; a clip that fails (bad joints)
    is reported and the others go on.
    """
    try:
        from tqdm import tqdm
    except ImportError:  # Blender's own Python has no tqdm
        def tqdm(items, **_kw):  # noqa: ANN001, ANN202
            return items

    settings = settings or RenderSettings()
    dataset, out = Path(dataset), Path(out)
    clips = dataset_clips(dataset, split)
    if only is not None:
        wanted = set(only)
        clips = [c for c in clips if c in wanted]
    clips = clips[: limit if limit is not None else None]
    check_egl()
    _check_settings(out, settings, dataset)
    for stale in out.glob(".*.tmp-*"):  # clip folders of a run that was killed mid-clip
        shutil.rmtree(stale, ignore_errors=True)
    todo = [c for c in clips if not is_rendered(out / c, settings)]
    summary = {"clips": len(clips), "rendered": 0, "skipped": len(clips) - len(todo), "failed": {}}
    if not todo:
        return summary
    with FrameRenderer(settings) as renderer:
        for clip_id in tqdm(todo, desc="render", unit="clip", disable=not progress):
            try:
                joints = load_clip_joints(dataset, clip_id)
            except (OSError, ValueError) as exc:
                summary["failed"][clip_id] = str(exc)
                report(f"skipped {clip_id}: {exc}")
                continue
            renderer.render(joints, out / clip_id)
            summary["rendered"] += 1
    return summary


# -- command line ------------------------------------------------------------------------------------------


def _parser() -> argparse.ArgumentParser:
    # the options are `mdd render`'s, which runs this module (the project's Python: all of mdd_core)
    from mdd_core.captioner.render_cmd import add_arguments

    p = argparse.ArgumentParser(prog="python -m blender_addon.render", description=__doc__.split("\n\n")[0])
    add_arguments(p)
    return p


def _stop_on_sigterm() -> object:
    """SIGTERM unwinds like Ctrl-C, so the clip being written is cleaned up."""
    import signal
    import threading

    def handler(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    if threading.current_thread() is threading.main_thread():
        return signal.signal(signal.SIGTERM, handler)
    return None


def _restore_sigterm(previous: object) -> None:
    import signal

    if previous is not None:
        signal.signal(signal.SIGTERM, previous)


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    previous = _stop_on_sigterm()
    try:
        return _main(args)
    finally:  # a caller's own SIGTERM handling (e.g. a test runner or a training loop) comes back
        _restore_sigterm(previous)


def _main(args: argparse.Namespace) -> int:
    try:
        settings = RenderSettings(frames=args.frames, size=args.size)
        source = Path(args.source)
        if source.suffix == ".npy":
            if not source.is_file():
                raise FileNotFoundError(f"{source}: file not found")
            paths = render_joints(np.load(source, allow_pickle=False), args.out, settings)
            print(f"wrote {len(paths)} frames to {args.out}")
            return 0
        only = None
        if args.clips:
            if not Path(args.clips).is_file():
                raise FileNotFoundError(f"--clips {args.clips}: file not found")
            only = Path(args.clips).read_text(encoding="utf-8").split()
        summary = render_dataset(source, args.out, settings, split=args.split, limit=args.limit, only=only,
                                 progress=not args.no_progress)
    except (RenderUnavailableError, OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("render: interrupted; run the same command again to continue", file=sys.stderr)
        return 130
    failed = summary["failed"]
    print(f"{args.out}: {summary['rendered']} clips rendered, {summary['skipped']} already there, "
          f"{len(failed)} failed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
