"""Captions from the action labels of HDM05 and ACCAD, in the style of HumanML3D's.

Each label maps to a few hand-written verb phrases (what a person annotating the clip would
say, checked against the motion where a label leaves it open: one ``elbowToKnee1Reps
LelbowStart`` rep brings the left elbow to the right knee only). The captions are
deterministic: phrase ``k`` gets subject ``k`` of ``a person`` / ``someone`` / ``the person``,
so a clip's captions read differently but never change between builds. ``{times}`` is the
number of repetitions when several consecutive HDM05 cuts of one take are joined
("" for one, " twice", " three times", ...). Mirrored clips get their captions through
:func:`mdd_core.data.captions.swap_left_right`, like every other caption of the corpus.

``steady`` labels describe every part of a take (walking, crawling), so they also caption
a window cut from a longer take; the others (``StandToWalk``, ``LieDown``) only a window that
covers most of the take.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

SUBJECTS = ("a person", "someone", "the person")


@dataclass(frozen=True)
class LabelText:
    phrases: tuple[str, ...]
    steady: bool = False


def _t(*phrases: str, steady: bool = False) -> LabelText:
    return LabelText(phrases, steady)


# HDM05's 11 cut classes held in ../shared/data/hdm05 (the class is the file name's middle part).
HDM05_LABELS: dict[str, LabelText] = {
    "depositFloorR": _t(
        "bends down and puts something on the floor with the right hand{times}",
        "squats down to set an object on the ground with the right hand{times}",
        "reaches down to the floor and places something there with the right hand{times}",
    ),
    "elbowToKnee1RepsLelbowStart": _t(
        "lifts the right knee and touches it with the left elbow{times}",
        "brings the left elbow down to the raised right knee{times}",
        "does an elbow to knee exercise, left elbow to right knee{times}",
    ),
    "grabHighR": _t(
        "reaches up high with the right hand and grabs something{times}",
        "stretches the right arm above the head to grab an object{times}",
        "raises the right hand high to take something from above{times}",
    ),
    "hopBothLegs1hops": _t(
        "hops on both legs{times}",
        "jumps up with both feet together{times}",
        "does a small jump on the spot with both feet{times}",
    ),
    "jogLeftCircle4StepsRstart": _t(
        "jogs in a circle to the left{times}",
        "jogs counterclockwise in a small circle, starting with the right foot{times}",
        "runs slowly around to the left in a curve{times}",
    ),
    "kickLFront1Reps": _t(
        "kicks forward with the left leg{times}",
        "does a front kick with the left foot{times}",
        "lifts the left leg and kicks to the front{times}",
    ),
    "lieDownFloor": _t(
        "lies down on the floor",
        "gets down on the ground and lies flat",
        "lowers themself down and lies on the floor",
    ),
    "rotateArmsBothBackward1Reps": _t(
        "circles both arms backward{times}",
        "rotates both arms backwards{times}",
        "swings both arms around in backward circles{times}",
    ),
    "sneak2StepsLStart": _t(
        "sneaks forward two steps, starting with the left foot{times}",
        "takes two slow, quiet steps forward{times}",
        "tiptoes forward carefully, left foot first{times}",
    ),
    "squat1Reps": _t(
        "squats down and stands back up{times}",
        "does a squat{times}",
        "bends the knees into a squat and rises again{times}",
    ),
    "throwBasketball": _t(
        "throws a basketball{times}",
        "throws a ball forward as if shooting a basket{times}",
        "makes a basketball throw{times}",
    ),
}  # fmt: skip

# ACCAD "Male1" takes: the label is the file name's action part (Male1_B10_WalkTurnLeft45 -> WalkTurnLeft45).
ACCAD_LABELS: dict[str, LabelText] = {
    "Stand": _t("stands still", "stands in place", "stands without moving much", steady=True),
    "Sway": _t("sways from side to side", "stands and sways the body", "rocks gently while standing", steady=True),
    "SwingArms": _t("swings the arms while standing", "stands and swings both arms",
                    "swings the arms back and forth", steady=True),
    "LookAround": _t("looks around", "stands and looks around", "turns the head to look around", steady=True),
    "PickUpBox": _t("bends down and picks up a box", "picks a box up from the floor", "lifts a box off the ground"),
    "LiftBox": _t("lifts a box", "picks up a box and lifts it", "raises a box up with both hands"),
    "Crouch": _t("crouches down", "squats down low", "goes into a crouch"),
    "CrouchToLie": _t("goes from a crouch to lying on the floor", "crouches and then lies down",
                      "lowers from a crouch into lying on the ground"),
    "LieDown": _t("lies down on the floor", "gets down and lies on the ground", "lies down flat"),
    "LieToCrouch": _t("gets up from lying down into a crouch", "rises from the floor to a crouch",
                      "goes from lying on the ground to crouching"),
    "CrawlForward": _t("crawls forward", "crawls forward on hands and knees", "moves forward on all fours",
                       steady=True),
    "CrawlBackward": _t("crawls backward", "crawls backwards on hands and knees", "moves backward on all fours",
                        steady=True),
    "Skipping": _t("skips forward", "skips along", "skips happily forward", steady=True),
    "StandToSkip": _t("starts skipping from standing", "stands and then skips forward",
                      "begins to skip forward"),
    "SkipToStand": _t("skips and then comes to a stop", "skips forward and stops",
                      "skips, slows down and stands still"),
    "StandToWalk": _t("starts walking from standing", "stands still and then walks forward", "begins to walk forward"),
    "WalkToStand": _t("walks forward and stops", "walks and then comes to a stop", "walks, slows down and stands"),
    "Walk": _t("walks forward", "walks straight ahead", "walks at a normal pace", steady=True),
    "StandToWalkBack": _t("starts walking backwards from standing", "stands and then walks backward",
                          "begins to walk backwards"),
    "WalkBackToStand": _t("walks backwards and stops", "walks backward and then stands still",
                          "walks back, slows down and stops"),
    "WalkBackwards": _t("walks backwards", "walks backward", "steps backwards", steady=True),
    "WalkBackTurnForward": _t("walks backwards, turns around and walks forward",
                              "walks backward, then turns and walks forward",
                              "backs up and then turns to walk forward"),
    "WalkBackToForward": _t("walks backwards and then walks forward", "walks backward, then forward again",
                            "changes from walking backward to walking forward"),
    "WalkToTurnLeft90": _t("walks forward and turns left", "walks and makes a 90 degree turn to the left",
                           "walks, then turns left and keeps walking"),
    "WalkTurnLeft45": _t("walks forward and turns slightly left", "walks and turns 45 degrees to the left",
                         "walks and veers to the left"),
    "WalkTurnLeft135": _t("walks forward and turns sharply left", "walks and turns 135 degrees to the left",
                          "walks and makes a sharp left turn"),
    "WalkTurnRight90": _t("walks forward and turns right", "walks and makes a 90 degree turn to the right",
                          "walks, then turns right and keeps walking"),
    "WalkTurnRight45": _t("walks forward and turns slightly right", "walks and turns 45 degrees to the right",
                          "walks and veers to the right"),
    "WalkTurnRight135": _t("walks forward and turns sharply right", "walks and turns 135 degrees to the right",
                           "walks and makes a sharp right turn"),
    "WalkTurnAround": _t("walks forward, turns around and walks back", "walks and turns around",
                         "walks, turns 180 degrees and walks back"),
    "WalkTrunChange": _t("walks and changes direction", "walks forward and turns to change direction",
                         "walks and turns one way, then the other"),
    "Walk2Hop2Walk": _t("walks, hops and keeps walking", "walks forward, does a hop and walks on",
                        "walks and hops once along the way"),
    "Walk2Leap2Walk": _t("walks, leaps forward and keeps walking", "walks and makes a big leap",
                         "walks, leaps and walks on"),
    "WalkToPickUpBox": _t("walks forward and picks up a box", "walks to a box and picks it up",
                          "walks, then bends down to pick up a box"),
    "WalkWithBox": _t("walks forward carrying a box", "walks while holding a box", "carries a box while walking",
                      steady=True),
    "PutDownBoxToWalk": _t("puts a box down and walks away", "sets down a box and starts walking",
                           "puts down a box, then walks forward"),
    "SideStepLeft": _t("side steps to the left", "steps sideways to the left", "moves to the left with side steps",
                       steady=True),
    "SideStepRight": _t("side steps to the right", "steps sideways to the right",
                        "moves to the right with side steps", steady=True),
    "WalkToCrouch": _t("walks forward and crouches down", "walks and then squats down low",
                       "walks, stops and crouches"),
    "CrouchToWalk": _t("gets up from a crouch and walks forward", "rises from crouching and walks",
                       "stands up from a crouch and starts walking"),
    "WalkToSkip": _t("walks and then starts skipping", "walks forward, then skips", "goes from walking to skipping"),
    "SkipToWalk": _t("skips and then walks", "skips forward, then walks", "goes from skipping to walking"),
    "StandToRun": _t("starts running from standing", "stands and then runs forward", "breaks into a run"),
    "RunToStand": _t("runs and then stops", "runs forward and comes to a stop", "runs, slows down and stands"),
    "Run": _t("runs forward", "runs straight ahead", "jogs forward quickly", steady=True),
    "RunToWalk": _t("runs and then slows to a walk", "runs forward, then walks", "goes from running to walking"),
    "WalkToRun": _t("walks and then starts running", "walks forward, then runs", "goes from walking to running"),
    "StandToRunBack": _t("starts running backwards from standing", "stands and then runs backward",
                         "begins to run backwards"),
    "RunBack": _t("runs backwards", "runs backward", "jogs backwards quickly", steady=True),
    "RunBackToStand": _t("runs backwards and stops", "runs backward and then stands still",
                         "runs back, slows down and stops"),
    "RunBackTurnRunForward": _t("runs backwards, turns around and runs forward",
                                "runs backward, then turns and runs forward",
                                "runs back, turns and runs ahead"),
    "RunBackStopRunForward": _t("runs backwards, stops and runs forward", "runs backward, then forward again",
                                "changes from running backward to running forward"),
    "RunTurnLeft90": _t("runs and turns left", "runs and makes a 90 degree turn to the left",
                        "runs, then turns left and keeps running"),
    "RunTurnLeft45": _t("runs and turns slightly left", "runs and turns 45 degrees to the left",
                        "runs and veers to the left"),
    "RunTurnLeft135": _t("runs and turns sharply left", "runs and turns 135 degrees to the left",
                         "runs and makes a sharp left turn"),
    "RunTurnRight90": _t("runs and turns right", "runs and makes a 90 degree turn to the right",
                         "runs, then turns right and keeps running"),
    "RunTurnRight45": _t("runs and turns slightly right", "runs and turns 45 degrees to the right",
                         "runs and veers to the right"),
    "RunTurnRight135": _t("runs and turns sharply right", "runs and turns 135 degrees to the right",
                          "runs and makes a sharp right turn"),
    "RunTurnAround": _t("runs, turns around and runs back", "runs and turns around",
                        "runs, turns 180 degrees and runs back"),
    "RunTurnChangeDirection": _t("runs and changes direction", "runs and turns to change direction",
                                 "runs and turns one way, then the other"),
    "Run2Hop2Walk": _t("runs, hops and then walks", "runs forward, hops and slows to a walk",
                       "runs, does a hop and walks on"),
    "Run2Jump2Walk": _t("runs, jumps and then walks", "runs forward, jumps and slows to a walk",
                        "runs, makes a jump and walks on"),
    "RunToPickupBox": _t("runs forward and picks up a box", "runs to a box and picks it up",
                         "runs, then bends down to grab a box"),
    "RunWithBox": _t("runs carrying a box", "runs while holding a box", "carries a box while running", steady=True),
    "PutDownBoxToRun": _t("puts a box down and runs away", "sets down a box and starts running",
                          "puts down a box, then runs forward"),
    "QuickSideStepLeft": _t("quickly side steps to the left", "steps quickly sideways to the left",
                            "shuffles fast to the left", steady=True),
    "QuickSideStepRight": _t("quickly side steps to the right", "steps quickly sideways to the right",
                             "shuffles fast to the right", steady=True),
    "RunToCrouch": _t("runs forward and crouches down", "runs and then squats down low", "runs, stops and crouches"),
    "CrouchToRun": _t("gets up from a crouch and runs forward", "rises from crouching and runs",
                      "springs up from a crouch into a run"),
}  # fmt: skip

_TIMES = {1: "", 2: " twice", 3: " three times", 4: " four times", 5: " five times", 6: " six times"}
_ACCAD_NAME = re.compile(r"^Male\d+_[A-Z]\d+_(?P<label>[A-Za-z0-9]+?)(?:_Take_\d+|_Working)?$")


def times_phrase(repetitions: int) -> str:
    """1 -> '', 2 -> ' twice', 3 -> ' three times', 12 -> ' 12 times'."""
    if repetitions < 1:
        raise ValueError(f"repetitions={repetitions}: must be at least 1")
    return _TIMES.get(repetitions, f" {repetitions} times")


def accad_label(stem: str) -> str | None:
    """``Male1_B19_WalkToPickUpBox_Working`` -> ``WalkToPickUpBox``; None if not an ACCAD take name."""
    m = _ACCAD_NAME.match(stem)
    return m["label"] if m else None


def label_text(source: str, label: str) -> LabelText | None:
    """The phrases of one label (``source`` is ``hdm05`` or ``accad``), None if the label is unknown."""
    table = {"hdm05": HDM05_LABELS, "accad": ACCAD_LABELS}.get(source)
    if table is None:
        raise ValueError(f"source={source!r}: expected 'hdm05' or 'accad'")
    return table.get(label)


def label_captions(source: str, label: str, repetitions: int = 1) -> list[str]:
    """HumanML3D-style sentences for one labelled clip, e.g. ('hdm05', 'squat1Reps', 2) ->
    ['a person squats down and stands back up twice.', 'someone does a squat twice.', ...].

    Raises:
        ValueError: unknown source or label (so that a new class is noticed, not captioned by its code name).
    """
    text = label_text(source, label)
    if text is None:
        raise ValueError(f"{source} label {label!r} has no caption templates (mdd_core/data/label_captions.py)")
    times = times_phrase(repetitions)
    return [f"{SUBJECTS[k % len(SUBJECTS)]} {p.format(times=times)}." for k, p in enumerate(text.phrases)]
