"""Which joints are the feet, hands and head of a rig: the one place jaxgait reads joint names.

Step detection, the root rebuild, rendering and the choice of a model's joints all ask the same
questions of a skeleton, and they get their answers here, by one rule.

Sides (:func:`side_of`)
-----------------------
A name is cut into words at separators (``_ . : | -`` and spaces) and at camel-case humps:
``mixamorig:LeftFoot`` -> ``mixamorig, left, foot``; ``CC_Base_L_Foot`` -> ``cc, base, l, foot``;
``Bip01 L Thigh`` -> ``bip, 01, l, thigh``; ``LFoot`` -> ``l, foot``; ``FootL`` -> ``foot, l``.
A word ``l`` / ``left`` (``r`` / ``right``) gives the side. So does a lower-case word that is a
side glued to a body word: ``lhip``, ``rfemur``, ``leftfoot``, ``footl`` (the body words are
listed in ``_BODY``). A lone lower-case ``l`` inside a word is not a side: ``Clavicle``,
``Pelvis``, ``lowerback`` have none. Names with both sides, or none, are central (``None``).

Feet (:func:`foot_joints`, :func:`find_feet`)
---------------------------------------------
For each side, among the non-helper joints of that side (helpers are named twist, share, nub,
end, ik, roll, helper, dummy, target or pole: ``CC_Base_L_ToeBaseShareBone``,
``LeftToe_End``):

- the *toes* are the joints named toe / toes / toebase / ball;
- the *ankle* is the deepest joint named foot or ankle (and not toe) that is an ancestor of one
  of the side's toes; when no foot joint has a toe below it, the shallowest foot joint;
- the *toe* is the child of the ankle named toe with the most descendants (``CC_Base_L_ToeBase``
  with its five toes wins over a leaf), else ``None``;
- the *tip* is the first End Site whose parent is the toe (the ankle when there is no toe), else
  ``None``. End Sites of deeper joints (single toes) are not used, so that the answer is the same
  on the rig and on its :func:`locomotion_joints` subset.

The two ankles must be different joints on different legs (neither an ancestor of the other).
``feet=`` overrides the search; it takes ``("LeftAnkle", "RightAnkle")`` (toes then found by the
rule), ``(("LeftAnkle", "LeftToe"), ("RightAnkle", "RightToe"))`` or
``{"left": ..., "right": ...}`` with either kind of value. :func:`find_feet` returns the override
form, so its answer can be stored and passed back as ``feet=``.

Locomotion joints (:func:`locomotion_joints`)
---------------------------------------------
The joints a gait model uses (the paper models 18): the union, in skeleton order, of the chains
from the root down to each ankle and toe, each hand (the shallowest joint of a side named hand or
wrist; with none, the deepest arm joint: clavicle, collar, shoulder, arm, upperarm, forearm,
lowerarm, elbow) and the head (the shallowest joint named head; with none, the deepest named
neck). Fingers, twist and share bones, face bones, props and single toes fall away, while every
joint a kept joint hangs from stays, so dropping joints never moves a kept one.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from typing import Literal

from ..errors import ConfigurationError

__all__ = [
    "FootJoints",
    "FeetOverride",
    "side_of",
    "foot_joints",
    "find_feet",
    "locomotion_joints",
]

Side = Literal["left", "right"]
SIDES: tuple[Side, Side] = ("left", "right")

FootJoints = tuple[tuple[int, int | None, int | None], tuple[int, int | None, int | None]]
"""((left ankle, left toe or None, left toe-tip End Site or None), (right ...)): indices."""

FootNames = str | Sequence[str]
FeetOverride = tuple[FootNames, FootNames] | Mapping[str, FootNames]
"""``(left, right)`` or ``{"left": ..., "right": ...}``; each an ankle name or (ankle, toe)."""

_SEPARATORS = re.compile(r"[\s_.:|\-]+")
_HUMPS = re.compile(r"[A-Z]?[a-z]+|[A-Z]+(?![a-z])|\d+")
_SIDE_WORDS = {"l": "left", "left": "left", "r": "right", "right": "right"}
# Body words a side may be glued to in a lower-case word (CMU's ASF ``lfemur``, ``rhumerus``,
# Blender's ``leftfoot``). A word ``l`` + rest is a side only if rest starts with one of these,
# which keeps ``lowerback``, ``ring``, ``root``, ``radius``, ``leg`` central.
_BODY = (
    "hip", "thigh", "up", "upper", "lower", "leg", "knee", "calf", "shin", "femur", "tibia",
    "foot", "ankle", "heel", "toe", "ball", "clavicle", "collar", "shoulder", "arm", "forearm",
    "humerus", "radius", "ulna", "elbow", "wrist", "hand", "finger", "thumb", "index",
    "middle", "mid", "ring", "pinky", "eye", "breast",
)
# ... and the body words a side may follow (``footl``, ``handright``): not ``up`` (``upright``).
_BODY_END = tuple(w for w in _BODY if w not in ("up", "upper", "lower", "mid")) + (
    "toes", "fingers",
)
_HELPERS = ("twist", "share", "nub", "end", "ik", "roll", "helper", "dummy", "target", "pole")
_ARM = ("clavicle", "collar", "shoulder", "arm", "elbow")


def _tokens(name: str) -> list[str]:
    return [w.lower() for part in _SEPARATORS.split(name) for w in _HUMPS.findall(part)]


def _parse(name: str) -> tuple[str | None, list[str]]:
    """(side or None, the words of the name with side marks taken off), lower case."""
    sides, words = set(), []
    for w in _tokens(name):
        if w in _SIDE_WORDS:
            sides.add(_SIDE_WORDS[w])
            continue
        for mark in ("left", "right", "l", "r"):
            if w.startswith(mark) and w[len(mark):].startswith(_BODY):
                sides.add(_SIDE_WORDS[mark])
                w = w[len(mark):]
                break
            if w.endswith(mark) and w[: -len(mark)].endswith(_BODY_END):
                sides.add(_SIDE_WORDS[mark])
                w = w[: -len(mark)]
                break
        words.append(w)
    return (sides.pop() if len(sides) == 1 else None), words


def side_of(name: str) -> Side | None:
    """The body side a joint name says: ``"left"``, ``"right"`` or ``None`` (central).

    See the module documentation for the rule. ``LeftFoot``, ``L_Foot``, ``Foot_L``, ``LFoot``,
    ``FootL``, ``l_ankle``, ``mixamorig:LeftFoot``, ``CC_Base_L_Foot``, ``Bip01 L Foot``,
    ``left.foot``, ``foot.L``, ``lhip`` are left; ``Clavicle``, ``Pelvis``, ``Hips``, ``Spine``,
    ``Neck`` are central.

    ```python
    side_of("CC_Base_R_Calf")   # 'right'
    side_of("Clavicle")         # None
    ```
    """
    return _parse(name)[0]


def _has(words: list[str], stems: Sequence[str]) -> bool:
    return any(stem in w for w in words for stem in stems)


def _is_helper(words: list[str]) -> bool:
    return any(w.startswith(_HELPERS) for w in words)


def _is_toe(words: list[str]) -> bool:
    return any(w.startswith("toe") or w == "ball" for w in words)


def _is_foot(words: list[str]) -> bool:
    return _has(words, ("foot", "ankle")) and not _is_toe(words)


class _Tree:
    """Depths, ancestry and descendant counts of a parent list in topological order."""

    def __init__(self, parents: Sequence[int]):
        self.parents = tuple(int(p) for p in parents)
        self.depth = []
        for p in self.parents:
            self.depth.append(0 if p < 0 else self.depth[p] + 1)
        self.descendants = [0] * len(self.parents)
        for j in range(len(self.parents) - 1, -1, -1):
            p = self.parents[j]
            if p >= 0:
                self.descendants[p] += self.descendants[j] + 1

    def chain(self, j: int) -> list[int]:
        """j and its ancestors up to the root."""
        out = []
        while j >= 0:
            out.append(j)
            j = self.parents[j]
        return out

    def is_ancestor(self, a: int, j: int) -> bool:
        return a != j and a in self.chain(j)


def _listing(names: Sequence[str], limit: int = 40) -> str:
    shown = ", ".join(repr(n) for n in names[:limit])
    more = len(names) - limit
    return f"[{shown}{f', ... ({more} more)' if more > 0 else ''}]"


_HOW_TO_OVERRIDE = (
    "name the feet with feet=(\"LeftFoot\", \"RightFoot\") (or ((ankle, toe), (ankle, toe)), "
    "or {\"left\": ..., \"right\": ...}); on the command line --feet LEFT,RIGHT"
)


def _side_joints(names: Sequence[str]) -> dict[str, list[tuple[int, list[str]]]]:
    out: dict[str, list[tuple[int, list[str]]]] = {"left": [], "right": []}
    for j, n in enumerate(names):
        side, words = _parse(n)
        if side is not None and not _is_helper(words):
            out[side].append((j, words))
    return out


def _toe_of(ankle: int, names: Sequence[str], tree: _Tree) -> int | None:
    toes = [j for j, p in enumerate(tree.parents) if p == ankle]
    children = [j for j in toes if not _is_helper(_parse(names[j])[1])]
    toes = [j for j in children if _is_toe(_parse(names[j])[1])]
    if not toes and _has(_parse(names[ankle])[1], ("ankle",)):
        # SMPL's L_Ankle -> L_Foot, Kinect's AnkleLeft -> FootLeft: the foot is the ball
        toes = [j for j in children if _is_foot(_parse(names[j])[1])]
    if not toes:
        return None
    return max(toes, key=lambda j: (tree.descendants[j], -j))


def _normalise_override(feet, names: Sequence[str]) -> tuple[tuple[str, ...], tuple[str, ...]]:
    if isinstance(feet, Mapping):
        extra = set(feet) - set(SIDES)
        if extra or set(feet) != set(SIDES):
            raise ConfigurationError(
                f"feet= as a mapping needs exactly the keys 'left' and 'right', got "
                f"{sorted(map(str, feet))}"
            )
        feet = (feet["left"], feet["right"])
    if isinstance(feet, str) or not isinstance(feet, Sequence) or len(feet) != 2:
        raise ConfigurationError(
            f"feet= must be (left, right) or {{'left': ..., 'right': ...}}, each an ankle name "
            f"or (ankle, toe); got {feet!r}"
        )
    out = []
    for side, value in zip(SIDES, feet):
        value = (value,) if isinstance(value, str) else tuple(value)
        if not 1 <= len(value) <= 2 or not all(isinstance(v, str) for v in value):
            raise ConfigurationError(
                f"the {side} foot in feet= must be an ankle name or (ankle, toe) names; got "
                f"{value!r}"
            )
        missing = [v for v in value if v not in names]
        if missing:
            raise ConfigurationError(
                f"feet= names {side} joint(s) {missing} that the skeleton does not have; its "
                f"joints are {_listing(names)}"
            )
        out.append(value)
    return out[0], out[1]


def foot_joints(
    joint_names: Sequence[str],
    parents: Sequence[int],
    end_site_parents: Sequence[int] = (),
    *,
    feet: FeetOverride | None = None,
) -> FootJoints:
    """The ankle, toe joint and toe-tip End Site of each foot, as indices.

    Found by the rule of the module documentation (ankle: the deepest side joint named foot or
    ankle above the side's toes; toe: its toe-named child with the most descendants; tip: an End
    Site of the toe, or of the ankle without a toe), or taken from ``feet=``.

    **Arguments:**

    - `joint_names`, `parents`: the skeleton (parents ``-1`` for the root, topological order).
    - `end_site_parents`: the joint each End Site hangs from.
    - `feet`: override, ``("LAnkle", "RAnkle")``, ``(("LAnkle", "LToe"), ("RAnkle", "RToe"))``
      or ``{"left": ..., "right": ...}``. An ankle alone gets its toe by the rule.

    **Returns:** ``((left_ankle, left_toe | None, left_tip | None), (right ...))``; the tip
    indexes the End Sites.

    **Raises:** :class:`jaxgait.ConfigurationError` naming the joints seen and how to override
    when a foot is not found, or what is wrong with ``feet=``.

    ```python
    foot_joints(skel.names, skel.parents, skel.end_site_parents)   # ((12, 13, 3), (16, 17, 4))
    ```
    """
    names = tuple(str(n) for n in joint_names)
    tree = _Tree(parents)
    if len(tree.parents) != len(names):
        raise ConfigurationError(f"{len(names)} joint names but {len(tree.parents)} parents")
    index = {n: j for j, n in enumerate(names)}
    picked: list[tuple[int, int | None]] = []
    if feet is not None:
        for side, value in zip(SIDES, _normalise_override(feet, names)):
            ankle = index[value[0]]
            named = side_of(value[0])
            if named is not None and named != side:
                raise ConfigurationError(
                    f"feet= gives {value[0]!r} as the {side} ankle but its name says {named}; "
                    "pass (left, right) in that order"
                )
            if len(value) == 2:
                toe = index[value[1]]
                if not tree.is_ancestor(ankle, toe):
                    raise ConfigurationError(
                        f"feet= gives {value[1]!r} as the {side} toe, but it is not below the "
                        f"ankle {value[0]!r}"
                    )
            else:
                toe = _toe_of(ankle, names, tree)
            picked.append((ankle, toe))
    else:
        by_side = _side_joints(names)
        for side in SIDES:
            joints = by_side[side]
            toes = [j for j, w in joints if _is_toe(w)]
            ankles = [j for j, w in joints if _is_foot(w)]
            above_toes = [a for a in ankles if any(tree.is_ancestor(a, t) for t in toes)]
            if above_toes:
                ankle = max(above_toes, key=lambda a: (tree.depth[a], -a))
            elif ankles:
                ankle = min(ankles, key=lambda a: (tree.depth[a], a))
            else:
                raise ConfigurationError(
                    f"no {side} foot found: no {side}-side joint is named foot or ankle (like "
                    f"'{side.capitalize()}Foot', 'Foot_{side[0].upper()}', "
                    f"'CC_Base_{side[0].upper()}_Foot'); the skeleton's {len(names)} joints are "
                    f"{_listing(names)}; {_HOW_TO_OVERRIDE}"
                )
            picked.append((ankle, _toe_of(ankle, names, tree)))
    (la, _), (ra, _) = picked
    if la == ra or tree.is_ancestor(la, ra) or tree.is_ancestor(ra, la):
        raise ConfigurationError(
            f"the left ankle {names[la]!r} and the right ankle {names[ra]!r} must be different "
            f"joints on different legs (neither above the other); {_HOW_TO_OVERRIDE}"
        )
    out = []
    for ankle, toe in picked:
        leaf = ankle if toe is None else toe
        tips = [k for k, p in enumerate(end_site_parents) if int(p) == leaf]
        out.append((ankle, toe, tips[0] if tips else None))
    return (out[0], out[1])


def find_feet(skeleton, *, feet: FeetOverride | None = None) -> tuple[tuple[str, ...], ...]:
    """Names of the joints whose points count for foot contacts: ``(left, right)``.

    Each side is ``(ankle, toe)``, or ``(ankle,)`` when the foot has no toe joint, by the rule of
    :func:`foot_joints` (which recognises ``LeftFoot``, ``Foot_L``, ``CC_Base_L_Foot``,
    ``mixamorig:LeftFoot``, ``Bip01 L Foot``, ``l_ankle`` and the like). The answer is a valid
    ``feet=`` override for every function that takes one.

    **Arguments:**

    - `skeleton`: a :class:`jaxgait.Skeleton`.
    - `feet`: override (see :func:`foot_joints`).

    **Returns:** ``(left_names, right_names)``, tuples of joint names.

    **Raises:** :class:`jaxgait.ConfigurationError` when a side has no foot (the message lists
    the joints and says how to pass ``feet=``).

    ```python
    left, right = jaxgait.find_feet(motion.skeleton)    # ('LeftFoot', 'LeftToe'), (...)
    ```
    """
    names = skeleton.names
    found = foot_joints(names, skeleton.parents, skeleton.end_site_parents, feet=feet)
    return tuple(
        tuple(names[j] for j in (ankle, toe) if j is not None) for ankle, toe, _ in found
    )


def locomotion_joints(
    skeleton, *, feet: FeetOverride | None = None, joints: Sequence[str] | None = None
) -> tuple[str, ...]:
    """The joints a gait model uses: the chains from the root to the feet, hands and head.

    The union, in skeleton order, of each joint's ancestor chain (itself up to the root) for:
    each ankle and toe (:func:`foot_joints`); each hand (the shallowest joint of that side named
    hand or wrist; with none, the deepest named clavicle, collar, shoulder, arm or elbow); the
    head (the shallowest joint named head; with none, the deepest named neck). Fingers, twist and
    share bones, face bones, props and single toes fall away; every joint a kept joint hangs from
    is kept, so that dropping the others never moves a kept joint. The synthetic walker keeps
    all its 18 joints, a Bandai-Namco rig all 21, a Character Creator rig 24 of its 100 (25 of 101
    with the dummy root ``RL_BoneRoot``).

    **Arguments:**

    - `skeleton`: a :class:`jaxgait.Skeleton`.
    - `feet`: foot override (see :func:`foot_joints`).
    - `joints`: your own selection instead of the rule; checked to exist, returned in skeleton
      order. Keep the ancestors of what you keep, or kept joints move when the rest is dropped.

    **Returns:** joint names in skeleton order.

    ```python
    keep = jaxgait.locomotion_joints(motion.skeleton)   # ('Hips', 'Spine', ..., 'RightToe')
    ```
    """
    names = tuple(skeleton.names)
    if joints is not None:
        joints = [joints] if isinstance(joints, str) else list(joints)
        missing = [n for n in joints if n not in names]
        if missing:
            raise ConfigurationError(
                f"joints= names {missing} that the skeleton does not have; its joints are "
                f"{_listing(names)}"
            )
        if not joints:
            raise ConfigurationError("joints= is empty; pass at least one joint name")
        chosen = set(joints)
        return tuple(n for n in names if n in chosen)
    tree = _Tree(skeleton.parents)
    ends: list[int] = []
    for ankle, toe, _ in foot_joints(names, skeleton.parents, skeleton.end_site_parents,
                                     feet=feet):
        ends += [ankle] if toe is None else [ankle, toe]
    by_side = _side_joints(names)
    for side in SIDES:
        hands = [j for j, w in by_side[side] if _has(w, ("hand", "wrist"))]
        arms = [j for j, w in by_side[side] if _has(w, _ARM)]
        if hands:
            ends.append(min(hands, key=lambda j: (tree.depth[j], j)))
        elif arms:
            ends.append(max(arms, key=lambda j: (tree.depth[j], -j)))
    words = [_parse(n)[1] for n in names]
    heads = [j for j, w in enumerate(words) if _has(w, ("head",))]
    necks = [j for j, w in enumerate(words) if _has(w, ("neck",))]
    if heads:
        ends.append(min(heads, key=lambda j: (tree.depth[j], j)))
    elif necks:
        ends.append(max(necks, key=lambda j: (tree.depth[j], -j)))
    keep = {a for j in ends for a in tree.chain(j)}
    return tuple(n for j, n in enumerate(names) if j in keep)
