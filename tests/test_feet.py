"""The one foot / side / joint-selection rule (jaxgait.motion._feet): naming conventions built into
small skeletons, tricky names, the real rigs in ../shared/data, overrides and error messages."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _bandai_cache import read_cached
from conftest import BANDAI, SHARED_DATA

from jaxgait import (
    SYNTHETIC_JOINTS,
    Skeleton,
    detect_steps,
    find_feet,
    foot_contacts,
    foot_joints,
    locomotion_joints,
    root_trajectory,
    side_of,
    synthetic_skeleton,
    synthetic_take,
)
from jaxgait import find_feet as steps_find_feet
from jaxgait import foot_joints as root_foot_joints
from jaxgait.errors import ConfigurationError
from jaxgait.internal import foot_points, limb_side, stance_from_boundaries

CMU_ICLONE = SHARED_DATA / "cmu-iclone"

# ----------------------------------------------------------------------------------------------
# naming conventions: a body of hips, spine, neck, head, two arms and two legs, named by each
# convention, plus the extras that rig carries (fingers, twist and share bones, helper leaves).

_BODY = (  # part, parent part; sided parts are built for both sides
    ("hips", None), ("spine", "hips"), ("neck", "spine"), ("head", "neck"),
    ("shoulder", "spine"), ("arm", "shoulder"), ("forearm", "arm"), ("hand", "forearm"),
    ("upleg", "hips"), ("leg", "upleg"), ("foot", "leg"), ("toe", "foot"),
)
_CENTRAL = ("hips", "spine", "neck", "head")
_SIDE_KEYS = {
    "left": {"Side": "Left", "S": "L", "s": "l", "side": "left"},
    "right": {"Side": "Right", "S": "R", "s": "r", "side": "right"},
}

# name templates ({Side} Left/Right, {S} L/R, {s} l/r, {side} left/right); a missing part (None)
# is left out of the body; extras are (name template, parent template), parents may be extras.
CONVENTIONS = {
    "mixamo": dict(
        hips="mixamorig:Hips", spine="mixamorig:Spine", neck="mixamorig:Neck",
        head="mixamorig:Head", shoulder="mixamorig:{Side}Shoulder", arm="mixamorig:{Side}Arm",
        forearm="mixamorig:{Side}ForeArm", hand="mixamorig:{Side}Hand",
        upleg="mixamorig:{Side}UpLeg", leg="mixamorig:{Side}Leg", foot="mixamorig:{Side}Foot",
        toe="mixamorig:{Side}ToeBase",
        extras=[("mixamorig:{Side}HandIndex1", "mixamorig:{Side}Hand"),
                ("mixamorig:{Side}HandIndex2", "mixamorig:{Side}HandIndex1"),
                ("mixamorig:{Side}Toe_End", "mixamorig:{Side}ToeBase"),
                ("mixamorig:HeadTop_End", "mixamorig:Head")],
    ),
    "character creator": dict(
        hips="CC_Base_Hip", spine="CC_Base_Spine01", neck="CC_Base_NeckTwist01",
        head="CC_Base_Head", shoulder="CC_Base_{S}_Clavicle", arm="CC_Base_{S}_Upperarm",
        forearm="CC_Base_{S}_Forearm", hand="CC_Base_{S}_Hand", upleg="CC_Base_{S}_Thigh",
        leg="CC_Base_{S}_Calf", foot="CC_Base_{S}_Foot", toe="CC_Base_{S}_ToeBase",
        extras=[("CC_Base_{S}_ToeBaseShareBone", "CC_Base_{S}_Foot"),
                ("CC_Base_{S}_BigToe1", "CC_Base_{S}_ToeBase"),
                ("CC_Base_{S}_PinkyToe1", "CC_Base_{S}_ToeBase"),
                ("CC_Base_{S}_CalfTwist01", "CC_Base_{S}_Calf"),
                ("CC_Base_{S}_KneeShareBone", "CC_Base_{S}_Calf"),
                ("CC_Base_{S}_ForearmTwist01", "CC_Base_{S}_Forearm"),
                ("CC_Base_{S}_Index1", "CC_Base_{S}_Hand"),
                ("CC_Base_FacialBone", "CC_Base_Head"), ("CC_Base_{S}_Eye", "CC_Base_FacialBone"),
                ("CC_Base_{S}_Breast", "CC_Base_Spine01")],
    ),
    "bandai-namco": dict(
        hips="Hips", spine="Spine", neck="Neck", head="Head", shoulder="Shoulder_{S}",
        arm="UpperArm_{S}", forearm="LowerArm_{S}", hand="Hand_{S}", upleg="UpperLeg_{S}",
        leg="LowerLeg_{S}", foot="Foot_{S}", toe="Toes_{S}", extras=[],
    ),
    "3ds max biped": dict(
        hips="Bip01 Pelvis", spine="Bip01 Spine", neck="Bip01 Neck", head="Bip01 Head",
        shoulder="Bip01 {S} Clavicle", arm="Bip01 {S} UpperArm", forearm="Bip01 {S} Forearm",
        hand="Bip01 {S} Hand", upleg="Bip01 {S} Thigh", leg="Bip01 {S} Calf",
        foot="Bip01 {S} Foot", toe="Bip01 {S} Toe0",
        extras=[("Bip01 {S} Toe0Nub", "Bip01 {S} Toe0"), ("Bip01 {S} Finger0", "Bip01 {S} Hand"),
                ("Bip01 HeadNub", "Bip01 Head")],
    ),
    "cmu asf": dict(
        hips="root", spine="lowerback", neck="lowerneck", head="head", shoulder="{s}clavicle",
        arm="{s}humerus", forearm="{s}radius", hand="{s}wrist", upleg="{s}femur",
        leg="{s}tibia", foot="{s}foot", toe="{s}toes",
        extras=[("{s}hand", "{s}wrist"), ("{s}fingers", "{s}hand"), ("{s}thumb", "{s}hand")],
    ),
    "blender": dict(
        hips="pelvis", spine="spine", neck="neck", head="head", shoulder="shoulder.{S}",
        arm="upper_arm.{S}", forearm="forearm.{S}", hand="hand.{S}", upleg="thigh.{S}",
        leg="shin.{S}", foot="foot.{S}", toe="toe.{S}",
        extras=[("heel.{S}", "foot.{S}"), ("f_index.01.{S}", "hand.{S}")],
    ),
    "l_ankle": dict(
        hips="pelvis", spine="spine", neck="neck", head="head", shoulder="{s}_shoulder",
        arm="{s}_upper_arm", forearm="{s}_elbow", hand="{s}_wrist", upleg="{s}_hip",
        leg="{s}_knee", foot="{s}_ankle", toe="{s}_toe", extras=[],
    ),
    "LFoot": dict(
        hips="Hips", spine="Spine", neck="Neck", head="Head", shoulder="{S}Collar",
        arm="{S}Shoulder", forearm="{S}Elbow", hand="{S}Wrist", upleg="{S}Thigh",
        leg="{S}Shin", foot="{S}Foot", toe="{S}Toe", extras=[("{S}FootIK", "Hips")],
    ),
    "FootL": dict(
        hips="Pelvis", spine="Spine", neck="Neck", head="Head", shoulder="Clavicle{S}",
        arm="UpperArm{S}", forearm="ForeArm{S}", hand="Hand{S}", upleg="Thigh{S}", leg="Calf{S}",
        foot="Foot{S}", toe="Ball{S}", extras=[],
    ),
    "Left_Foot": dict(
        hips="Hips", spine="Spine", neck="Neck", head="Head", shoulder="{Side}_Shoulder",
        arm="{Side}_Arm", forearm="{Side}_ForeArm", hand="{Side}_Hand", upleg="{Side}_UpLeg",
        leg="{Side}_Leg", foot="{Side}_Foot", toe="{Side}_Toe", extras=[],
    ),
    "left.foot": dict(
        hips="hips", spine="spine", neck="neck", head="head", shoulder="{side}.shoulder",
        arm="{side}.arm", forearm="{side}.forearm", hand="{side}.hand", upleg="{side}.thigh",
        leg="{side}.shin", foot="{side}.foot", toe="{side}.toe", extras=[],
    ),
    "LeftAnkle, no hands, no toes": dict(
        hips="Hips", spine="Chest", neck="Neck", head="Head", shoulder="{Side}Shoulder",
        arm="{Side}Elbow", forearm=None, hand=None, upleg="{Side}Hip", leg="{Side}Knee",
        foot="{Side}Ankle", toe=None, extras=[],
    ),
    "L_Foot, no head": dict(
        hips="Root", spine="Spine1", neck="Neck", head=None, shoulder="{S}_Clavicle",
        arm="{S}_UpperArm", forearm="{S}_Forearm", hand="{S}_Hand", upleg="{S}_Thigh",
        leg="{S}_Calf", foot="{S}_Foot", toe="{S}_ToeBase", extras=[("{S}_Thumb1", "{S}_Hand")],
    ),
    # SMPL / SMPL-X (AMASS conversions) and Kinect: the joint named foot is the ball of the
    # foot, below the one named ankle
    "smpl": dict(
        hips="Pelvis", spine="Spine1", neck="Neck", head="Head", shoulder="{S}_Collar",
        arm="{S}_Shoulder", forearm="{S}_Elbow", hand="{S}_Wrist", upleg="{S}_Hip",
        leg="{S}_Knee", foot="{S}_Ankle", toe="{S}_Foot", extras=[("{S}_Hand", "{S}_Wrist")],
    ),
    "smpl-x": dict(
        hips="pelvis", spine="spine1", neck="neck", head="head", shoulder="{side}_collar",
        arm="{side}_shoulder", forearm="{side}_elbow", hand="{side}_wrist", upleg="{side}_hip",
        leg="{side}_knee", foot="{side}_ankle", toe="{side}_foot",
        extras=[("{side}_index1", "{side}_wrist"), ("jaw", "head")],
    ),
    "kinect": dict(
        hips="SpineBase", spine="SpineMid", neck="Neck", head="Head", shoulder="Shoulder{Side}",
        arm="Elbow{Side}", forearm=None, hand="Wrist{Side}", upleg="Hip{Side}",
        leg="Knee{Side}", foot="Ankle{Side}", toe="Foot{Side}",
        extras=[("Hand{Side}", "Wrist{Side}"), ("HandTip{Side}", "Hand{Side}")],
    ),
    "unreal": dict(
        hips="pelvis", spine="spine_01", neck="neck_01", head="head", shoulder="clavicle_{s}",
        arm="upperarm_{s}", forearm="lowerarm_{s}", hand="hand_{s}", upleg="thigh_{s}",
        leg="calf_{s}", foot="foot_{s}", toe="ball_{s}",
        extras=[("calf_twist_01_{s}", "calf_{s}"), ("index_01_{s}", "hand_{s}")],
    ),
    "unity humanoid": dict(
        hips="Hips", spine="Spine", neck="Neck", head="Head", shoulder="{Side}Shoulder",
        arm="{Side}UpperArm", forearm="{Side}LowerArm", hand="{Side}Hand",
        upleg="{Side}UpperLeg", leg="{Side}LowerLeg", foot="{Side}Foot", toe="{Side}Toes",
        extras=[("{Side}UpperLegTwist", "{Side}UpperLeg"), ("Jaw", "Head"),
                ("{Side}Eye", "Head")],
    ),
}


def _fill(template: str, side: str) -> str:
    return template.format(**_SIDE_KEYS[side])


def build(conv: dict):
    """(Skeleton, body joint names, {side: (foot, toe or None)}) of one naming convention."""
    rows = []  # (name, parent name)
    for part, parent in _BODY:
        for side in (("left", "right") if part not in _CENTRAL else ("left",)):
            if conv[part] is None:
                continue
            name = _fill(conv[part], side)
            up = parent
            while up is not None and conv[up] is None:  # skip a missing part
                up = dict(_BODY)[up]
            rows.append((name, None if up is None else _fill(conv[up], side)))
    body = [n for n, _ in rows]
    for name, parent in conv["extras"]:
        for side in ("left", "right"):
            row = (_fill(name, side), _fill(parent, side))
            if row not in rows:
                rows.append(row)
    names = [n for n, _ in rows]
    parents = [-1 if p is None else names.index(p) for _, p in rows]
    # topological order: sort by depth, keeping the order within a depth
    depth = []
    for p in parents:
        depth.append(0 if p < 0 else depth[p] + 1)
    order = sorted(range(len(names)), key=lambda j: (depth[j], j))
    names = [names[j] for j in order]
    parents = [-1 if parents[j] < 0 else order.index(parents[j]) for j in order]
    # End Sites under every leaf joint
    leaves = [j for j in range(len(names)) if j not in parents]
    skel = Skeleton(names, parents, np.full((len(names), 3), 0.1), leaves,
                    np.full((len(leaves), 3), 0.05))
    feet = {side: (_fill(conv["foot"], side), None if conv["toe"] is None
                   else _fill(conv["toe"], side)) for side in ("left", "right")}
    return skel, [n for n in names if n in body], feet


@pytest.mark.parametrize("convention", sorted(CONVENTIONS))
def test_naming_conventions_agree(convention):
    skel, body, feet = build(CONVENTIONS[convention])
    found = foot_joints(skel.names, skel.parents, skel.end_site_parents)
    names = skel.names
    for side, (ankle, toe, tip) in zip(("left", "right"), found):
        want_ankle, want_toe = feet[side]
        assert names[ankle] == want_ankle
        assert (None if toe is None else names[toe]) == want_toe
        leaf = ankle if toe is None else toe
        if leaf in skel.end_site_parents:
            assert skel.end_site_parents[tip] == leaf
        else:
            assert tip is None
        assert side_of(want_ankle) == side
        assert limb_side(want_ankle) == ("left", "right").index(side)
    left, right = find_feet(skel)
    assert left == tuple(n for n in feet["left"] if n is not None)
    assert right == tuple(n for n in feet["right"] if n is not None)
    # the pieces of the library ask the same rule
    assert steps_find_feet(skel) == (left, right)
    assert root_foot_joints(skel.names, skel.parents, skel.end_site_parents) == found
    # locomotion: exactly the body, in skeleton order; no finger, twist, share bone, face bone
    keep = locomotion_joints(skel)
    assert keep == tuple(body)
    # the answer of find_feet is a valid override that gives the same joints
    assert foot_joints(skel.names, skel.parents, skel.end_site_parents,
                       feet=(left, right)) == found
    assert locomotion_joints(skel, feet=(left, right)) == keep


@pytest.mark.parametrize("name, side", [
    ("Clavicle", None), ("Pelvis", None), ("Hips", None), ("Spine", None), ("Neck", None),
    ("LowerBack", None), ("lowerback", None), ("Root", None), ("RL_BoneRoot", None),
    ("CC_Base_Hip", None), ("CC_Base_Pelvis", None), ("Bip01 Pelvis", None), ("Bip01", None),
    ("upperneck", None), ("Ring", None), ("root", None), ("Upright", None), ("Head", None),
    ("joint_Root", None), ("Chest", None), ("Spine1", None), ("LeftRightHand", None),
    ("LowerLeg_L", "left"), ("L_Thigh", "left"), ("lfemur", "left"), ("Bip01 L Thigh", "left"),
    ("CC_Base_L_Clavicle", "left"), ("LHip", "left"), ("lToe", "left"), ("foot.L", "left"),
    ("thigh.l", "left"), ("LeftToeBase", "left"), ("Toes_L", "left"), ("lhip", "left"),
    ("mixamorig:LeftFoot", "left"), ("LEFTFOOT", "left"), ("leftfoot", "left"),
    ("footl", "left"), ("Left_Foot", "left"), ("left.foot", "left"), ("FootL", "left"),
    ("LFoot", "left"), ("l_ankle", "left"), ("LeftAnkle", "left"),
    ("RightUpLeg", "right"), ("rhip", "right"), ("R_Calf", "right"), ("CC_Base_R_Eye", "right"),
    ("Hand_R", "right"), ("Bip01 R Foot", "right"), ("rtibia", "right"), ("RFoot", "right"),
    ("handright", "right"), ("r_ankle", "right"),
])
def test_side_of_tricky_names(name, side):
    assert side_of(name) == side
    assert limb_side(name) == {"left": 0, "right": 1, None: 2}[side]


# ----------------------------------------------------------------------------------------------
# the synthetic walker and the real rigs


def test_synthetic_walker_keeps_its_18_joints():
    skel = synthetic_skeleton()
    assert locomotion_joints(skel) == SYNTHETIC_JOINTS
    assert find_feet(skel) == (("LeftFoot", "LeftToe"), ("RightFoot", "RightToe"))


def _cmu_iclone(stem: str):
    path = CMU_ICLONE / f"{stem}.bvh"
    if not path.is_file():
        pytest.skip(f"real motion capture not found at {path} (../shared/data is absent)")
    return read_cached(path)


# the step counts of ../shared/data/cmu-iclone/SOURCE.md
@pytest.mark.parametrize("stem, n_steps", [("002_01", 4), ("002_02", 4), ("005_01", 7),
                                           ("006_01", 6)])
def test_character_creator_rigs(stem, n_steps):
    motion = _cmu_iclone(stem)
    skel = motion.skeleton
    names = skel.names
    found = foot_joints(names, skel.parents, skel.end_site_parents)
    # the ToeBase with its five toes, not the leaf ToeBaseShareBone; no End Site on either
    assert [(names[a], names[t], tip) for a, t, tip in found] == [
        ("CC_Base_L_Foot", "CC_Base_L_ToeBase", None),
        ("CC_Base_R_Foot", "CC_Base_R_ToeBase", None)]
    keep = locomotion_joints(skel)
    dummy_root = names[0] == "RL_BoneRoot"
    assert len(names) == 100 + dummy_root
    assert len(keep) == 24 + dummy_root
    # no limb twist, share bone, single toe, finger or face bone (the neck twists carry the
    # head, so they stay)
    assert not any(w in n for n in keep for w in ("CalfTwist", "ThighTwist", "armTwist",
                                                 "Share", "Toe1", "Index", "Eye", "Jaw"))
    assert {"CC_Base_L_Hand", "CC_Base_R_Hand", "CC_Base_Head", "CC_Base_NeckTwist01"} <= set(keep)
    # step detection and the root rebuild use the same ankles
    assert steps_find_feet(skel) == tuple(
        (names[a], names[t]) for a, t, _ in
        root_foot_joints(names, skel.parents, skel.end_site_parents))
    assert detect_steps(motion).n_steps == n_steps


def test_character_creator_root_rebuild_runs_and_travels_like_the_recording():
    # issue 11: synthesis stopped here with "no left ankle joint found"
    motion = _cmu_iclone("005_01")
    sk = motion.skeleton
    seg = detect_steps(motion)
    feet = root_foot_joints(sk.names, sk.parents, sk.end_site_parents)
    b = seg.boundaries

    @jax.jit
    def rebuild(rotations, ends, swing):
        pts = foot_points(sk.parents, sk.offsets, sk.end_site_parents, sk.end_site_offsets,
                          rotations, feet)
        return root_trajectory(pts, stance_from_boundaries(ends, swing, rotations.shape[0]))

    swing = jnp.asarray([lab.endswith("left") for lab in seg.labels])
    root = np.asarray(rebuild(jnp.asarray(motion.rotations[b[0]:b[-1]]),
                              jnp.asarray(b[1:] - b[0], jnp.float64), swing))
    recorded = motion.root_positions[b[0]:b[-1]]
    travel = np.linalg.norm((recorded[-1] - recorded[0])[[0, 2]])
    rebuilt = np.linalg.norm((root[-1] - root[0])[[0, 2]])
    assert travel > 3.0  # 7 steps of a 1.1 m/s walk
    assert abs(rebuilt - travel) < 0.1 * travel  # measured: 4.28 m rebuilt, 4.47 m recorded


def test_bandai_namco_rigs(bandai_dir):
    for path in (bandai_dir / "dataset-1" / "dataset-1_walk_active_001.bvh",
                 bandai_dir / "dataset-2" / "dataset-2_walk_active_001.bvh"):
        if not path.is_file():
            pytest.skip(f"{path} is not in {BANDAI}")
        skel = read_cached(path).skeleton
        names = skel.names
        found = foot_joints(names, skel.parents, skel.end_site_parents)
        assert [(names[a], names[t]) for a, t, _ in found] == [("Foot_L", "Toes_L"),
                                                             ("Foot_R", "Toes_R")]
        for _, toe, tip in found:
            assert skel.end_site_parents[tip] == toe
        assert locomotion_joints(skel) == names  # all 21 body joints
        assert len(names) == 21
        assert steps_find_feet(skel) == (("Foot_L", "Toes_L"), ("Foot_R", "Toes_R"))
        assert root_foot_joints(names, skel.parents, skel.end_site_parents) == found


# ----------------------------------------------------------------------------------------------
# overrides and error messages


def _cc():
    return build(CONVENTIONS["character creator"])[0]


def test_overrides_in_all_three_forms():
    skel = _cc()
    names, parents, es = skel.names, skel.parents, skel.end_site_parents
    idx = names.index
    default = foot_joints(names, parents, es)
    pair = ("CC_Base_L_Foot", "CC_Base_R_Foot")
    assert foot_joints(names, parents, es, feet=pair) == default  # toes by the rule
    # an explicit toe wins over the rule: here the share bone (an End Site is under it)
    share = (("CC_Base_L_Foot", "CC_Base_L_ToeBaseShareBone"),
             ("CC_Base_R_Foot", "CC_Base_R_ToeBaseShareBone"))
    got = foot_joints(names, parents, es, feet=share)
    for (ankle, toe, tip), (a_name, t_name) in zip(got, share):
        assert (ankle, toe) == (idx(a_name), idx(t_name)) and es[tip] == toe
    mapping = {"right": share[1], "left": "CC_Base_L_Foot"}
    got = foot_joints(names, parents, es, feet=mapping)
    assert got[0] == default[0] and got[1][1] == idx("CC_Base_R_ToeBaseShareBone")
    assert find_feet(skel, feet=mapping) == (("CC_Base_L_Foot", "CC_Base_L_ToeBase"), share[1])
    toes = {"CC_Base_L_ToeBase", "CC_Base_R_ToeBase"}
    assert set(locomotion_joints(skel, feet=share)) == (
        set(locomotion_joints(skel)) - toes | {share[0][1], share[1][1]})
    # an ankle that is not named as a foot is fine when the user says so
    calves = ("CC_Base_L_Calf", "CC_Base_R_Calf")
    got = foot_joints(names, parents, es, feet=calves)
    assert [(a, t) for a, t, _ in got] == [(idx("CC_Base_L_Calf"), None),
                                           (idx("CC_Base_R_Calf"), None)]


def test_overrides_reach_step_detection():
    motion, steps = synthetic_take(0, "normal", key=jax.random.key(1), n_steps=4)
    default = foot_contacts(motion)
    for feet in (("LeftFoot", "RightFoot"), (("LeftFoot", "LeftToe"), ("RightFoot", "RightToe")),
                 {"left": "LeftFoot", "right": ("RightFoot", "RightToe")}):
        np.testing.assert_array_equal(foot_contacts(motion, feet=feet), default)
        assert detect_steps(motion, feet=feet).labels == steps.labels
    # the sides swapped: contacts would swap too, so it is refused
    with pytest.raises(ConfigurationError, match="name says right"):
        foot_contacts(motion, feet=("RightFoot", "LeftFoot"))


@pytest.mark.parametrize("feet, message", [
    (("CC_Base_L_Foot", "NoSuchFoot"), r"\['NoSuchFoot'\].*does not have.*CC_Base_Hip"),
    (("CC_Base_Head", "CC_Base_Head"), "different joints on different legs"),
    (("CC_Base_Hip", "CC_Base_R_Foot"), "different joints on different legs"),
    (("CC_Base_R_Foot", "CC_Base_L_Foot"), "'CC_Base_R_Foot' as the left ankle.*says right"),
    ((("CC_Base_L_Foot", "CC_Base_R_ToeBase"), "CC_Base_R_Foot"), "not below the ankle"),
    ({"left": "CC_Base_L_Foot"}, "keys 'left' and 'right'"),
    ({"left": "CC_Base_L_Foot", "right": "CC_Base_R_Foot", "middle": "x"}, "keys"),
    (("CC_Base_L_Foot", "CC_Base_R_Foot", "CC_Base_Hip"), r"\(left, right\)"),
    ("CC_Base_L_Foot", r"\(left, right\)"),
    ((("CC_Base_L_Foot", "CC_Base_L_ToeBase", "CC_Base_L_BigToe1"), "CC_Base_R_Foot"),
     r"ankle name or \(ankle, toe\)"),
])
def test_bad_overrides_say_what_is_wrong(feet, message):
    skel = _cc()
    for call in (lambda: foot_joints(skel.names, skel.parents, skel.end_site_parents, feet=feet),
                 lambda: find_feet(skel, feet=feet),
                 lambda: locomotion_joints(skel, feet=feet)):
        with pytest.raises(ConfigurationError, match=message):
            call()


def test_missing_feet_name_the_joints_and_the_override():
    skel = Skeleton(["Hips", "Spine", "LeftUpLeg", "RightUpLeg"], [-1, 0, 0, 0], np.zeros((4, 3)))
    for call in (lambda: find_feet(skel), lambda: locomotion_joints(skel),
                 lambda: foot_joints(skel.names, skel.parents, ())):
        with pytest.raises(ConfigurationError) as err:
            call()
        text = str(err.value)
        assert "no left foot" in text
        assert "['Hips', 'Spine', 'LeftUpLeg', 'RightUpLeg']" in text
        assert 'feet=("LeftFoot", "RightFoot")' in text and "--feet LEFT,RIGHT" in text
    # one side only
    one = Skeleton(["Hips", "LeftFoot"], [-1, 0], np.zeros((2, 3)))
    with pytest.raises(ConfigurationError, match="no right foot"):
        find_feet(one)
    # a long list is cut
    many = [f"Bone{i:03d}" for i in range(120)]
    big = Skeleton(many, [-1] + list(range(119)), np.zeros((120, 3)))
    with pytest.raises(ConfigurationError, match=r"'Bone039', \.\.\. \(80 more\)\]") as err:
        find_feet(big)
    assert "Bone040" not in str(err.value)


def test_locomotion_joints_from_the_user():
    skel = _cc()
    mine = ("CC_Base_L_Foot", "CC_Base_Hip", "CC_Base_L_Calf")
    assert locomotion_joints(skel, joints=mine) == ("CC_Base_Hip", "CC_Base_L_Calf",
                                                     "CC_Base_L_Foot")
    with pytest.raises(ConfigurationError, match=r"\['Knee'\].*does not have"):
        locomotion_joints(skel, joints=["CC_Base_Hip", "Knee"])
    with pytest.raises(ConfigurationError, match="empty"):
        locomotion_joints(skel, joints=[])
