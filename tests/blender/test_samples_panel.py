"""The panel's sample picker (``mdd.activate_sample``, one button per sample) and Add/Replace on regenerate:
in-process generation with the tiny saved pipeline, failures and cancels that leave the scene as it was."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
pytestmark = pytest.mark.blender

from addon_helpers import (  # noqa: E402
    build_target_armature,
    evaluated_joints,
    fixture_motion,
    scene_snapshot,
    target_rest_y,
)

from blender_addon import generate, keying, operators, panel  # noqa: E402
from blender_addon.bone_names import PRESETS  # noqa: E402
from blender_addon.keying import key_motion  # noqa: E402
from blender_addon.retarget import guess_mapping, motion_keyer  # noqa: E402
from blender_addon.rig import build_rig  # noqa: E402
from mdd_core.errors import GenerationCancelled  # noqa: E402

ROOT = str(Path(__file__).resolve().parents[2])
PROMPT = "a person walks forward"


@pytest.fixture
def addon(bpy_scene, tiny_model):
    """The add-on enabled the legacy way, its model folder the tiny pipeline; 2 samples of 40 frames, 2 steps."""
    import addon_utils

    if ROOT not in sys.path:
        sys.path.append(ROOT)
    addon_utils.enable("blender_addon", default_set=True, handle_error=lambda e: (_ for _ in ()).throw(e))
    bpy.context.preferences.addons["blender_addon"].preferences.model_dir = str(tiny_model)
    s = bpy_scene.mdd
    s.prompt, s.length_unit, s.length_frames, s.samples, s.steps, s.seed, s.guidance_scale = (
        PROMPT, "FRAMES", 40, 2, 2, 5, 1.5)  # fmt: skip
    s.use_model_defaults = False
    yield bpy_scene
    addon_utils.disable("blender_addon", default_set=True)


def _user_rig(scene):
    """An SMPL-22 rig with the user's own action (not the add-on's), the panel's target."""
    obj = build_rig(scene, name="Actor")
    own = bpy.data.actions.new("my hand-made take")
    if hasattr(own, "slots"):  # layered actions (4.4+): a slot named after the object (BLENDER.md §4)
        own.slots.new(id_type="OBJECT", name=obj.name)
    own.use_fake_user = True
    obj.animation_data_create().action = own
    scene.mdd.target = obj
    return obj


def _tracks(obj):
    return [(t.name, t.mute, [st.action.name for st in t.strips]) for t in obj.animation_data.nla_tracks]


class _Layout:
    """Records a panel's ``draw``: the properties it shows and the operators with their settings."""

    def __init__(self) -> None:
        self.props: list[str] = []
        self.ops: list[tuple[str, dict, object]] = []

    def prop(self, data, name, **_kw):
        assert name in data.bl_rna.properties, name
        self.props.append(name)

    def operator(self, idname, **kw):
        category, name = idname.split(".")
        assert hasattr(getattr(bpy.ops, category), name), idname
        props = type("Props", (), {})()
        self.ops.append((idname, kw, props))
        return props

    def __getattr__(self, _name):  # row(), column(), box(), grid_flow(), label(), ...: the same recorder
        return lambda *a, **k: self


def _draw() -> _Layout:
    layout = _Layout()
    panel.MDD_PT_main.draw(type("Panel", (), {"layout": layout})(), bpy.context)
    return layout


def test_panel_shows_a_button_per_sample_and_the_button_shows_that_sample(addon):
    obj = build_rig(addon, name="Actor")
    motions = np.stack([fixture_motion(c)[:40] for c in ("01_walk_turn", "03_jump", "04_sit_down")])
    key_motion(obj, motions, name="three", scene=addon)
    addon.mdd.target = obj
    layout = _draw()
    buttons = [(kw["text"], kw["depress"], props.action) for op, kw, props in layout.ops if op == "mdd.activate_sample"]
    assert buttons == [("0", True, "three [0]"), ("1", False, "three [1]"), ("2", False, "three [2]")]
    assert "regenerate" in layout.props
    assert bpy.ops.mdd.activate_sample(action="three [2]") == {"FINISHED"}
    assert [t.mute for t in obj.animation_data.nla_tracks] == [True, True, False]  # the others: muted strips
    assert obj.animation_data.action.name == "three [2]"
    np.testing.assert_allclose(evaluated_joints(obj, [1, 20, 40]), motions[2, [0, 19, 39]], atol=1e-5)
    buttons = [(kw["text"], kw["depress"]) for op, kw, _ in _draw().ops if op == "mdd.activate_sample"]
    assert buttons == [("0", False), ("1", False), ("2", True)]
    addon.mdd.target = None  # a new rig will be made: no samples, nothing to replace
    layout = _draw()
    assert "regenerate" not in layout.props and not [op for op, *_ in layout.ops if op == "mdd.activate_sample"]


def test_add_keeps_earlier_samples_replace_removes_only_the_addons_own(addon):
    obj = _user_rig(addon)
    other = build_rig(addon, name="Other")  # another armature's samples are not this target's
    key_motion(other, fixture_motion("03_jump")[:40], name="other jump", scene=addon)
    assert bpy.ops.mdd.generate() == {"FINISHED"}  # Add (the default): first batch, the user's action stashed
    assert bpy.ops.mdd.generate() == {"FINISHED"}
    names = [f"{PROMPT} [0]", f"{PROMPT} [1]", f"{PROMPT} [0].001", f"{PROMPT} [1].001"]
    assert [t[0] for t in _tracks(obj)] == [keying.STASH_TRACK, *names]
    assert obj.animation_data.action.name == f"{PROMPT} [0].001"
    addon.mdd.regenerate = "REPLACE"
    assert bpy.ops.mdd.generate() == {"FINISHED"}
    assert _tracks(obj) == [(keying.STASH_TRACK, True, ["my hand-made take"]),
                            (f"{PROMPT} [0]", False, [f"{PROMPT} [0]"]), (f"{PROMPT} [1]", True, [f"{PROMPT} [1]"])]
    assert sorted(a.name for a in bpy.data.actions) == sorted(["my hand-made take", "other jump [0]", f"{PROMPT} [0]",
                                                               f"{PROMPT} [1]"])  # fmt: skip
    assert obj.animation_data.action.name == f"{PROMPT} [0]"
    assert [b for op, kw, b in _draw().ops if op == "mdd.activate_sample"][1].action == f"{PROMPT} [1]"


def test_replace_keeps_an_action_another_object_still_uses(bpy_scene):
    obj = build_rig(bpy_scene, name="Actor")
    old = key_motion(obj, fixture_motion("01_walk_turn")[:40], name="walk", scene=bpy_scene).actions[0]
    user = build_rig(bpy_scene, name="Copy")
    user.animation_data_create().nla_tracks.new().strips.new("shared", 1, old)  # the user reused the action
    new = key_motion(obj, fixture_motion("03_jump")[:40], name="jump", scene=bpy_scene)
    assert keying.replace_samples(new) == ["walk [0]"]
    assert [t.name for t in obj.animation_data.nla_tracks] == ["jump [0]"] and "walk [0]" in bpy.data.actions


def test_replace_on_a_failed_or_cancelled_generation_leaves_the_scene_exactly_as_it_was(addon, monkeypatch):
    obj = _user_rig(addon)
    assert bpy.ops.mdd.generate() == {"FINISHED"}
    addon.mdd.regenerate = "REPLACE"
    before = scene_snapshot(addon)

    def cancelled(*_a, **_k):
        def fn(request, callback):
            raise GenerationCancelled("Generation cancelled; the scene is unchanged")

        return fn

    with monkeypatch.context() as mp:
        mp.setattr(operators, "find_generate_fn", cancelled)
        assert bpy.ops.mdd.generate() == {"CANCELLED"}
    assert scene_snapshot(addon) == before
    with monkeypatch.context() as mp:  # joints of the wrong length: refused before keying
        mp.setattr(operators, "find_generate_fn", lambda *a, **k: lambda r, c: np.zeros((2, 44, 22, 3)))
        with pytest.raises(RuntimeError, match="expected 2 samples of 40 frames"):
            bpy.ops.mdd.generate()
    assert scene_snapshot(addon) == before and obj.animation_data.action.name == f"{PROMPT} [0]"


def test_replace_when_retargeting_fails_keeps_the_earlier_samples(bpy_scene):
    """A Mixamo target keyed before; the new keying fails on a broken bone map: nothing is removed or added."""
    rig = build_target_armature({j: "mixamorig:" + b for j, b in PRESETS["MIXAMO"].items()},
                                target_rest_y(np.ones(22)), units=100.0)  # fmt: skip
    motion = np.stack([fixture_motion("01_walk_turn")[:40]] * 2)
    req = generate.GenerationRequest(((PROMPT, 40),), samples=2)
    generate.generate_into_scene(bpy_scene, req, lambda r, c: motion, target=rig, keyer=motion_keyer())
    tracks, acts = _tracks(rig), sorted(a.name for a in bpy.data.actions)
    _, mapping = guess_mapping(rig)
    del mapping["L_knee"]
    with pytest.raises(ValueError, match="unmapped required bones: L_knee"):
        generate.generate_into_scene(bpy_scene, req, lambda r, c: motion, target=rig, replace=True,
                                     keyer=motion_keyer(mapping=mapping))  # fmt: skip
    assert _tracks(rig) == tracks and sorted(a.name for a in bpy.data.actions) == acts
    keyed = generate.generate_into_scene(bpy_scene, req, lambda r, c: motion, target=rig, replace=True,
                                         keyer=motion_keyer())  # fmt: skip
    assert [t[0] for t in _tracks(rig)] == [f"{PROMPT} [0]", f"{PROMPT} [1]"] and keyed.actions[0].name == tracks[0][0]

