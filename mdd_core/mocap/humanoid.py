"""SMPL-22 from any humanoid hierarchy: joint names read fuzzily, then the tree decides.

For rigs that no preset in :mod:`mdd_core.mocap.rigs` names (Xsens MVN, Perception Neuron,
Rokoko, OptiTrack Motive, Vicon, Unreal Mannequin, Second Life/OpenSim, Truebones, LaFAN1,
100STYLE, MocapNET/BODY25 and other exporters), :func:`match_humanoid` finds the 22 joints:

1. **Names, fuzzily.** Namespaces and exporter prefixes go (``mixamorig1:``, ``Bip01 ``,
   ``Character1_``, ``CC_Base_``, ``DEF-``); names split into words at case changes and
   separators (``RightUpLeg`` -> right up leg, ``lShldr`` -> l shldr, ``thigh_l`` -> thigh l,
   ``rhip`` -> r hip). A side is ``left``/``l``/``lft`` or ``right``/``r``/``rt``; the words
   that matter are the foot (foot, ankle), the hand (hand, wrist), toes, head and neck. A rig that names
   no foot, hand or head (``leg_joint_L_3``, ``Skeleton_neck_joint_2``) gets the end of its leg, arm and
   neck chains instead.
2. **The tree.** The foot and hand of each side are the shallowest joints so named; the
   pelvis is where the two legs meet, the chest where the two arms meet. Along the chain
   from the root to a foot (twist, roll and helper joints skipped) the last three joints are
   hip, knee and ankle; to a hand, wrist, elbow, shoulder, and the collar before them when
   the chain has a side joint there. So it does not matter whether a rig calls its upper arm
   ``Arm``, ``UpArm``, ``Shoulder`` (Xsens, 100STYLE) or ``Shldr`` (Second Life).
3. **The spine**, whatever its joint count (one ``Chest`` or ``Spine..Spine4``), is the chain
   from the pelvis to the neck; spine1/2/3 are placed on it at 23 %, 49 % and 60 % of its
   length, where SMPL's spine joints sit between its pelvis and neck (0.12, 0.26 and 0.32 m
   up a 0.53 m chain on HumanML3D's template).

What was matched to what is returned as a report (printed by ``mdd import``).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mdd_core.mocap.rigs import Point, RigPreset, UnknownRigError
from mdd_core.skeleton import SMPL22_JOINT_NAMES

SPINE_FRACTIONS = {"spine1": 0.23, "spine2": 0.49, "spine3": 0.60}
_PREFIX = re.compile(
    r"^(mixamorig\d*[_ ]?|bip0*1[_ ]?|bip[_ ]|character\d*_|cc_base_|def[-_]|org[-_]|b_|jnt_|j_)", re.IGNORECASE
)
_LEFT, _RIGHT = {"left", "l", "lft", "lt"}, {"right", "r", "rgt", "rt"}
_FOOT, _HAND, _TOE = {"foot", "ankle"}, {"hand", "wrist"}, {"toe", "toes", "toebase", "ball", "toe0"}
_HELPER = {
    "twist", "roll", "nub", "end", "site", "null", "helper", "dummy", "share", "ik", "pole", "target", "effector",
}  # fmt: skip
_FINGER = {"thumb", "index", "middle", "ring", "pinky", "little", "finger", "fingers", "pinkie"}
_LEG, _ARM = {"leg", "thigh", "shin", "knee", "calf"}, {"arm", "forearm", "elbow"}  # limbs without a named end
_KEYWORDS = _FOOT | _HAND | _TOE | {"head", "neck", "hip", "hips", "knee", "shoulder", "elbow", "shldr", "collar",
                                    "thigh", "shin", "arm", "leg", "forearm", "clavicle", "pelvis", "spine", "chest"}


def name_words(name: str) -> list[str]:
    """``mixamorig:LeftUpLeg`` -> [left, up, leg]; ``lShldr`` -> [l, shldr]; ``thigh_l`` -> [thigh, l];
    ``rhip`` -> [r, hip]."""
    base = re.split(r"[:|]", name)[-1]
    base = _PREFIX.sub("", base)
    base = re.sub(r"(?<=[a-z0-9])(?=[A-Z])|(?<=[A-Z])(?=[A-Z][a-z])", " ", base)
    words = [w for w in re.split(r"[\s_\-.]+", base.lower()) if w]
    out: list[str] = []
    for w in words:
        w = re.sub(r"(?<=[a-z])\d+$", "", w)  # Spine1, neck_01, toe1-1: the word without its number
        if w not in _KEYWORDS and len(w) > 2 and w[0] in "lr" and w[1:] in _KEYWORDS:
            out += [w[0], w[1:]]  # BODY25-style 'rhip', 'lshoulder'
        else:
            out.append(w)
    return out


def side_of(words: Sequence[str]) -> str | None:
    if any(w in _LEFT for w in words):
        return "L"
    if any(w in _RIGHT for w in words):
        return "R"
    return None


@dataclass
class HumanoidMatch:
    """The result of :func:`match_humanoid`: a preset and, per SMPL joint, the source point used."""

    preset: RigPreset
    report: dict[str, str]

    def report_line(self) -> str:
        return ", ".join(f"{j} <- {self.report[j]}" for j in SMPL22_JOINT_NAMES)


class _Tree:
    def __init__(self, names: Sequence[str], parents: Sequence[int]) -> None:
        self.names = list(names)
        self.parents = [int(p) for p in parents]
        self.words = [name_words(n) for n in names]
        self.depth = []
        for p in self.parents:
            self.depth.append(0 if p < 0 else self.depth[p] + 1)
        self.children: dict[int, list[int]] = {}
        for k, p in enumerate(self.parents):
            self.children.setdefault(p, []).append(k)

    def path(self, k: int) -> list[int]:
        """Root -> ``k``, inclusive."""
        out = []
        while k >= 0:
            out.append(k)
            k = self.parents[k]
        return out[::-1]

    def helper(self, k: int) -> bool:
        words = set(self.words[k])
        return bool(words & _HELPER) or self.names[k].endswith("_end")

    def chain(self, k: int) -> list[int]:
        return [j for j in self.path(k) if not self.helper(j) or j == k]

    def shallowest(self, wanted: set[str], side: str | None) -> int | None:
        found = [
            k for k, w in enumerate(self.words)
            if set(w) & wanted and side_of(w) == side and not set(w) & (_FINGER | _HELPER) and not self.helper(k)
        ]  # fmt: skip
        return min(found, key=lambda k: (self.depth[k], k)) if found else None

    def limb_end(self, limb: set[str], side: str, part: str) -> int | None:
        """The ankle (``part='foot'``) or wrist of a limb whose joints are named only ``limb`` words and a side: the
        deepest such joint, or for a foot the one above it when it ends a chain of four or more (hip, knee, ankle,
        toe)."""
        named = [k for k, w in enumerate(self.words)
                 if set(w) & limb and side_of(w) == side and not set(w) & (_FINGER | _HELPER) and not self.helper(k)]
        if not named:
            return None
        end = max(named, key=lambda k: (self.depth[k], k))
        chain = [k for k in self.path(end) if k in named]
        if part == "foot" and len(chain) >= 4 and not self.children.get(end):
            return self.parents[end]
        return end

    def lca(self, a: int, b: int) -> int:
        pa = self.path(a)
        pb = set(self.path(b))
        return next(k for k in reversed(pa) if k in pb)


def match_humanoid(names: Sequence[str], parents: Sequence[int], rest: np.ndarray, *,
                   toes: bool = True) -> HumanoidMatch:  # fmt: skip
    """A preset for a humanoid skeleton: ``names``/``parents`` in file order, ``rest`` (P, 3) one frame's positions.

    ``toes=False`` (a rig to key, not mocap to read) accepts an ankle with nothing below it: its foot joint is then
    the ankle itself.

    Raises:
        UnknownRigError: what could not be found (e.g. "no joint named like a left hand").
    """
    tree = _Tree(names, parents)
    problems: list[str] = []
    ends: dict[str, int] = {}
    for side, word in (("L", "left"), ("R", "right")):
        for part, wanted in (("foot", _FOOT), ("hand", _HAND)):
            k = tree.shallowest(wanted, side)
            if k is None and not any(set(w) & wanted for w in tree.words):
                # a rig that names no foot (hand) at all, on either side: the end of the limb named leg (arm), as
                # Khronos' CesiumMan; one hand missing of two is a missing hand, not a forearm to take instead
                k = tree.limb_end(_LEG if part == "foot" else _ARM, side, part)
            if k is None:
                problems.append(f"no joint named like a {word} {part} ({' or '.join(sorted(wanted))})")
            else:
                ends[side + part] = k
    if problems:
        raise UnknownRigError("; ".join(problems))
    pelvis = tree.lca(ends["Lfoot"], ends["Rfoot"])
    chest = tree.lca(ends["Lhand"], ends["Rhand"])
    joints: dict[str, Point] = {"pelvis": Point(names[pelvis])}
    for side in ("L", "R"):
        leg = tree.chain(ends[side + "foot"])
        leg = leg[leg.index(pelvis) + 1 :] if pelvis in leg else []
        if len(leg) < 3:
            problems.append(
                f"the {side} leg has {len(leg)} joints below the pelvis {names[pelvis]!r}, need hip, knee, ankle"
            )
            continue
        hip, knee, ankle = leg[-3:]
        toe = _toe(tree, ankle)
        if toe is None and toes:
            problems.append(f"nothing below the {side} ankle {names[ankle]!r} to place the foot (toe) joint")
            continue
        arm = tree.chain(ends[side + "hand"])
        arm = arm[arm.index(chest) + 1 :] if chest in arm else []
        if len(arm) < 3:
            problems.append(f"the {side} arm has {len(arm)} joints below {names[chest]!r}, need shoulder, elbow, wrist")
            continue
        shoulder, elbow, wrist = arm[-3:]
        collar = Point(names[arm[-4]]) if len(arm) >= 4 else Point(names[chest], names[shoulder], 0.5)
        joints |= {
            f"{side}_hip": Point(names[hip]), f"{side}_knee": Point(names[knee]), f"{side}_ankle": Point(names[ankle]),
            f"{side}_collar": collar, f"{side}_shoulder": Point(names[shoulder]),
            f"{side}_elbow": Point(names[elbow]), f"{side}_wrist": Point(names[wrist]),
        }  # fmt: skip
        joints[f"{side}_foot"] = Point(names[toe if toe is not None else ankle])  # toes=False: the ankle itself
    head = tree.shallowest({"head"}, None)
    if head is None:  # no head by name: the last joint of a neck chain of two or more (neck_joint_1, neck_joint_2)
        necks = [k for k, w in enumerate(tree.words) if "neck" in w and chest in tree.path(k) and k != chest]
        last = max(necks, key=lambda k: (tree.depth[k], k), default=None)
        if last is not None and not tree.children.get(last) and sum(k in necks for k in tree.path(last)) >= 2:
            head = last
    if head is None or chest not in tree.path(head):
        problems.append(f"no joint named like a head below the chest {names[chest]!r}")
    if problems:
        raise UnknownRigError("; ".join(problems))
    spine = tree.chain(head)
    spine = spine[spine.index(pelvis) :]
    neck_k = next((k for k in spine if "neck" in tree.words[k] and tree.depth[k] > tree.depth[chest]), None)
    if neck_k is None:
        neck_k = spine[spine.index(chest) + 1] if spine.index(chest) + 1 < spine.index(head) else None
    joints["head"] = Point(names[head])
    if neck_k is None:
        joints["neck"] = Point(names[chest], names[head], 0.5)
        to_neck = spine[: spine.index(chest) + 1]
    else:
        joints["neck"] = Point(names[neck_k])
        to_neck = spine[: spine.index(neck_k) + 1]
    for joint, fraction in SPINE_FRACTIONS.items():
        joints[joint] = _along(names, to_neck, rest, fraction)
    preset = RigPreset(
        name="auto",
        description="matched by joint names and hierarchy (mdd_core.mocap.humanoid)",
        joints=joints,
        notes="pelvis where the legs meet, chest where the arms meet, spine joints placed along the spine chain",
    )
    return HumanoidMatch(preset, {j: str(p) for j, p in joints.items()})


def _toe(tree: _Tree, ankle: int) -> int | None:
    """The toe joint below the ankle: one named like a toe, else the first child (End Sites included)."""
    queue = list(tree.children.get(ankle, []))
    seen = list(queue)
    while queue:
        k = queue.pop(0)
        if set(tree.words[k]) & _TOE and not set(tree.words[k]) & _FINGER:
            return k
        queue += tree.children.get(k, [])
        seen += tree.children.get(k, [])
    kids = tree.children.get(ankle, [])
    return kids[0] if kids else None


def _along(names: Sequence[str], chain: list[int], rest: np.ndarray, fraction: float) -> Point:
    """The point ``fraction`` of the way along the polyline of ``chain``'s joints, as a Point on one segment."""
    if len(chain) == 1:
        return Point(names[chain[0]])
    seg = np.linalg.norm(np.diff(rest[chain], axis=0), axis=1)
    total = float(seg.sum())
    if total <= 0:
        return Point(names[chain[0]])
    target = fraction * total
    run = 0.0
    for k, length in enumerate(seg):
        if run + length >= target or k == len(seg) - 1:
            t = 0.0 if length <= 0 else min(1.0, (target - run) / length)
            return Point(names[chain[k]], names[chain[k + 1]], round(t, 3))
        run += length
    raise AssertionError("unreachable")
