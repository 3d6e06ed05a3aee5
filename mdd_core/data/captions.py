"""Captions made by honest means where no human caption exists.

Two sources, both documented in the README's corpus section:

* :func:`normalise_cmu_description` turns CMU's short trial descriptions
  ("playground - climb, sit, dangle legs") into sentences in HumanML3D's style
  ("a person climbs, sits and dangles legs on a playground."). A small verb lexicon
  conjugates the first word of each action; anything else is kept verbatim after
  "a person performs". Two-person notes and other bookkeeping are dropped.
* :func:`describe_motion` derives phrases from the joints themselves: speed (stands,
  walks slowly, walks, runs), direction relative to the body (forward, backward,
  sideways), net turning (left/right, about 90/180 degrees), jumps (both feet off the
  floor with the pelvis rising), crouches and arm raises. Thresholds are physical
  quantities stated next to each rule.

:func:`swap_left_right` mirrors a caption the way HumanML3D does for its 'M' clips.
"""

from __future__ import annotations

import re

import numpy as np

# Third-person forms of the verbs that start CMU's action phrases.
_VERBS = {
    "walk": "walks", "run": "runs", "jog": "jogs", "jump": "jumps", "hop": "hops", "climb": "climbs",
    "sit": "sits", "stand": "stands", "swing": "swings", "hang": "hangs", "dance": "dances", "kick": "kicks",
    "punch": "punches", "strike": "strikes", "turn": "turns", "bend": "bends", "lift": "lifts", "rise": "rises",
    "scoop": "scoops", "wash": "washes", "balance": "balances", "step": "steps", "stretch": "stretches",
    "wave": "waves", "throw": "throws", "catch": "catches", "pick": "picks", "put": "puts", "push": "pushes",
    "pull": "pulls", "lean": "leans", "drop": "drops", "go": "goes", "descend": "descends", "dangle": "dangles",
    "rock": "rocks", "lower": "lowers", "raise": "raises", "reach": "reaches", "crawl": "crawls",
    "march": "marches", "skip": "skips", "shuffle": "shuffles", "sneak": "sneaks", "stride": "strides",
    "navigate": "navigates", "veer": "veers", "spin": "spins", "twist": "twists", "squat": "squats",
    "kneel": "kneels", "lie": "lies", "roll": "rolls", "carry": "carries", "drink": "drinks", "eat": "eats",
    "point": "points", "clap": "claps", "look": "looks", "shake": "shakes", "box": "boxes", "fight": "fights",
    "dribble": "dribbles", "shoot": "shoots", "pass": "passes", "swim": "swims", "fall": "falls",
    "get": "gets", "play": "plays", "sweep": "sweeps", "mop": "mops", "stumble": "stumbles", "limp": "limps",
    "tiptoe": "tiptoes", "bow": "bows", "salute": "salutes", "cartwheel": "cartwheels", "flip": "flips",
    "stop": "stops", "start": "starts", "wait": "waits", "rest": "rests", "hold": "holds", "open": "opens",
    "close": "closes", "unscrew": "unscrews", "screw": "screws", "investigate": "investigates",
}  # fmt: skip
_GERUNDS = {"walking": "walk", "running": "run", "jogging": "jog", "jumping": "jump", "dancing": "dance",
            "stretching": "stretch", "marching": "march", "balancing": "balance", "boxing": "box",
            "climbing": "climb", "sitting": "sit", "standing": "stand", "turning": "turn", "hopping": "hop",
            "kicking": "kick", "punching": "punch", "waving": "wave", "swinging": "swing"}  # fmt: skip
_CONTEXTS = {"playground": "on a playground", "dance": "while dancing", "basketball": "while playing basketball",
             "soccer": "while playing soccer", "boxing": "while boxing", "story": "while telling a story",
             "conversation": "in a conversation", "golf": "while playing golf"}  # fmt: skip
_NOISE = re.compile(r"\((?:\d+ subjects?[^)]*|human subject|subject [ab])\)|\b\d+ subjects?\b.*$", re.IGNORECASE)
_UNUSABLE = {"unknown", "", "clean", "range of motion", "story", "repeated"}


def _split_camel(text: str) -> str:
    """'WalkStraight' -> 'walk straight', 'JumpForward' -> 'jump forward'."""
    return re.sub(r"(?<=[a-z])(?=[A-Z])", " ", text)


def _verb_of(word: str) -> str | None:
    """Base form of ``word`` if it is a known verb (base, 3rd person, or gerund form)."""
    if word in _VERBS:
        return word
    if word in _GERUNDS:
        return _GERUNDS[word]
    for stem in (word[:-2], word[:-1]) if word.endswith("s") else ():
        if stem in _VERBS:
            return stem
    if word.endswith("ing"):
        for stem in (word[:-3], word[:-3] + "e", word[:-4]):
            if stem in _VERBS:
                return stem
    return None


def _action_phrase(action: str) -> str | None:
    action = re.sub(r"^(and|then)\s+", "", action.strip())
    if " or " in action:  # "run or jog" -> "runs or jogs"
        parts = [_action_phrase(a) for a in action.split(" or ")]
        return " or ".join(p for p in parts if p) or None
    words = action.split()
    if not words:
        return None
    verb = _verb_of(words[0])
    if verb is not None:
        return " ".join([_VERBS[verb], *words[1:]])
    if words[0].endswith("ing"):  # "fishing" -> "is fishing"
        return f"is {action}"
    return f"performs {action}"


def _join(phrases: list[str]) -> str:
    if len(phrases) == 1:
        return phrases[0]
    return ", ".join(phrases[:-1]) + " and " + phrases[-1]


def normalise_cmu_description(description: str) -> str | None:
    """Turn one CMU trial description into a HumanML3D-style sentence, or None if it says nothing
    about the movement (e.g. 'unknown', 'clean', 'range of motion')."""
    text = _split_camel(description.strip()).replace("_", " ")
    animal = "(human subject)" in text.lower()  # CMU's animal imitations: "elephant (human subject)"
    text = re.sub(r"\b[a-z]+\d+\b", "", _NOISE.sub("", text), flags=re.IGNORECASE)
    text = text.strip().strip(",;. ").lower()
    text = text.replace("/", " or ").replace('"', "").replace("...", "")
    text = re.sub(r"\s+", " ", text)
    if text in _UNUSABLE:
        return None
    if animal and " " not in text:
        article = "an" if text[0] in "aeiou" else "a"
        return f"a person moves like {article} {text}."
    context = None
    if " - " in text:
        head, _, rest = text.partition(" - ")
        context, text = head.strip(), rest.strip()
    actions = [a.strip() for a in re.split(r",|;| then | and ", text) if a.strip()]
    phrases = [p for p in (_action_phrase(a) for a in actions) if p]
    if not phrases:
        return None
    sentence = "a person " + _join(phrases)
    if context:
        sentence += " " + _CONTEXTS.get(context, f"({context})")
    return sentence + "."


def swap_left_right(text: str) -> str:
    """Swap 'left' and 'right' (and 'clockwise'/'counterclockwise') as HumanML3D does for mirrored clips."""
    pairs = {"left": "right", "right": "left", "clockwise": "counterclockwise", "counterclockwise": "clockwise",
             "anticlockwise": "clockwise"}  # fmt: skip

    def repl(match: re.Match[str]) -> str:
        word = match.group(0)
        out = pairs[word.lower()]
        return out.capitalize() if word[0].isupper() else out

    return re.sub(r"\b(left|right|counterclockwise|anticlockwise|clockwise)\b", repl, text, flags=re.IGNORECASE)


# ---------------------------------------------------------------------------------------
# Phrases derived from the motion itself. Joints are canonical HumanML3D positions:
# metres, Y up, floor at 0, the person starts facing +Z with its left side at +X.
PELVIS, L_HIP, R_HIP, L_ANKLE, R_ANKLE, L_FOOT, R_FOOT, HEAD = 0, 1, 2, 7, 8, 10, 11, 15
L_SHOULDER, R_SHOULDER, L_WRIST, R_WRIST = 16, 17, 20, 21

STAND_SPEED = 0.25  # m/s of the pelvis over the ground: below this the person stays in place
RUN_SPEED = 2.2  # m/s: typical walk-run transition is about 2 m/s
SLOW_WALK_SPEED = 0.8
TURN_DEGREES = 45.0  # net heading change that counts as a turn
JUMP_CLEARANCE = 0.10  # m: both feet at least this high, at the same time
CROUCH_RATIO = 0.70  # pelvis lower than this fraction of its standing height
ARM_RAISE_MARGIN = 0.05  # m: a wrist this far above the head


def _heading(joints: np.ndarray) -> np.ndarray:
    """Facing angle about +Y (radians, 0 = +Z, positive toward +X = the person's left) per frame."""
    across = (joints[:, R_HIP] - joints[:, L_HIP]) + (joints[:, R_SHOULDER] - joints[:, L_SHOULDER])
    forward = np.cross(np.array([0.0, 1.0, 0.0]), across)  # Y x across points to the front
    return np.unwrap(np.arctan2(forward[:, 0], forward[:, 2]))


def describe_motion(joints: np.ndarray, fps: float = 20.0) -> list[str]:
    """Short captions derived from the joints (T, 22, 3), e.g. ['a person walks forward and turns left.']."""
    joints = np.asarray(joints, dtype=np.float64)
    if joints.ndim != 3 or joints.shape[1:] != (22, 3) or len(joints) < 2:
        raise ValueError(f"joints: expected (T>=2, 22, 3), got {joints.shape}")
    duration = (len(joints) - 1) / fps
    root = joints[:, PELVIS]
    ground = root[:, [0, 2]]
    step = np.diff(ground, axis=0)
    speed = float(np.linalg.norm(step, axis=1).sum() / duration)
    heading = _heading(joints)
    # Direction of travel relative to the body: the displacement expressed in the facing frame.
    fwd = np.stack([np.sin(heading[:-1]), np.cos(heading[:-1])], axis=1)
    left = np.stack([np.cos(heading[:-1]), -np.sin(heading[:-1])], axis=1)
    along = float((step * fwd).sum())
    lateral = float((step * left).sum())

    phrases: list[str] = []
    if speed < STAND_SPEED:
        locomotion = "stands in place"
    else:
        verb = "runs" if speed > RUN_SPEED else ("walks slowly" if speed < SLOW_WALK_SPEED else "walks")
        if abs(lateral) > abs(along) * 1.2:
            locomotion = f"{verb} sideways to the {'left' if lateral > 0 else 'right'}"
        elif along < 0:
            locomotion = f"{verb} backward"
        else:
            locomotion = f"{verb} forward"
    phrases.append(locomotion)

    turn = float(np.degrees(heading[-1] - heading[0]))
    if abs(turn) >= TURN_DEGREES:
        side = "left" if turn > 0 else "right"
        amount = " around" if abs(turn) >= 150 else ""
        phrases.append(f"turns{amount} to the {side}" if amount else f"turns {side}")

    feet_low = np.minimum(
        np.minimum(joints[:, L_ANKLE, 1], joints[:, L_FOOT, 1]), np.minimum(joints[:, R_ANKLE, 1], joints[:, R_FOOT, 1])
    )
    rest_foot = np.percentile(feet_low, 10)
    airborne = feet_low - rest_foot > JUMP_CLEARANCE
    standing_height = np.percentile(root[:, 1], 90)
    typical_height = np.median(root[:, 1])
    if airborne.any() and root[airborne, 1].max() > typical_height + JUMP_CLEARANCE / 2:
        phrases.append("jumps")
    if root[:, 1].min() < CROUCH_RATIO * standing_height:
        phrases.append("crouches down")
    head_y = joints[:, HEAD, 1]
    raised_l = (joints[:, L_WRIST, 1] > head_y + ARM_RAISE_MARGIN).any()
    raised_r = (joints[:, R_WRIST, 1] > head_y + ARM_RAISE_MARGIN).any()
    if raised_l and raised_r:
        phrases.append("raises both arms above the head")
    elif raised_l or raised_r:
        phrases.append(f"raises the {'left' if raised_l else 'right'} arm above the head")

    main = "a person " + _join(phrases) + "."
    captions = [main]
    if len(phrases) > 1:  # a second, shorter caption helps the text side generalise
        captions.append("a person " + phrases[0] + ".")
    return captions
