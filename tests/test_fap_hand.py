"""FAPs against values worked out by hand.

Both routes to a FAP — processing's (`facecap.fap`, through `take_faps` and `fapu_profile`) and
the synthetic truth's (`facecap.synth.truefaps`) — are checked against numbers written here from
../shared/FAP.md, not against each other: a wrong sign, unit, side or feature point in either
one gives a different number.

Head axes: +x toward the subject's own left, +y up. One FAPU is a neutral distance / 1024; with
the default profile: ES = 64/1024 = 0.0625 mm, ENS = 45/1024 mm, MNS = 17/1024 mm and
MW = 55/1024 mm (the default layout's lip corners sit at x = ±27.5 mm).
"""

from dataclasses import replace

import numpy as np
import pytest
from numpy.testing import assert_allclose

import facecap.fap
import facecap.synth.truefaps as truefaps
from facecap.fap import Fapu, FapuProfile, faps_from_displacements, head_faps
from facecap.layout import load_layout
from facecap.process.pipeline import fapu_profile, take_faps
from facecap.process.rectify import Rectified, RectifyMethod
from facecap.synth import SynthParams, SynthTake
from facecap.synth.render import rotation_matrix

LAYOUT = load_layout()
DEFAULT_MM = {"es0_mm": 64.0, "ens0_mm": 45.0, "mns0_mm": 17.0, "mw0_mm": 55.0}

# Frame 0: markers' displacements (dx, dy) from the neutral face, mm. Unlisted markers stay.
MOVES = {
    "chin_l": (1.0, -9.0),  # with chin_r: the chin bottom 2.1 is their mean, (0.6, -8.0)
    "chin_r": (0.2, -7.0),
    "lip_upper_mid": (0.0, 1.5),  # 8.1
    "lip_lower_mid": (0.0, -6.0),  # 8.2
    "lip_corner_l": (3.0, 2.0),  # 8.3: out to the subject's left, and up
    "lip_corner_r": (-2.5, -1.0),  # 8.4: out to the subject's right, and down
    "lip_upper_l": (1.0, 0.8),  # 8.5
    "lip_upper_r": (-1.0, -1.2),  # 8.6
    "lip_lower_l": (0.5, -4.0),  # 8.7
    "lip_lower_r": (0.0, -3.4),  # 8.8
    "brow_l_inner": (-1.0, 3.2),  # 4.1: up, and toward the midline (the subject's right)
    "brow_r_inner": (0.5, 2.0),  # 4.2: up, and toward the midline (the subject's left)
    "brow_l_middle": (0.0, 2.7),  # 4.3
    "brow_r_middle": (0.0, -1.8),  # 4.4
    "brow_l_outer": (0.0, 1.35),  # 4.5
    "brow_r_outer": (0.0, 0.9),  # 4.6
    "cheek_l": (0.75, 1.8),  # 5.1
    "cheek_r": (0.5, -0.9),  # 5.2: toward the left, and down
    "nose_tip": (-0.45, 0.9),  # 9.3: bent to the subject's right, and up
}

# Frame 0's FAPs: the displacement along the FAP's positive direction / one FAPU.
HAND = {
    3: 481.882353,  # open_jaw, + down, MNS: 2.1 goes 8.0 down → 8.0 / (17/1024)
    4: -90.352941,  # lower_t_midlip, + down, MNS: 8.1 goes 1.5 up → -1.5 / (17/1024)
    5: -361.411765,  # raise_b_midlip, + up, MNS: 8.2 goes 6.0 down → -6.0 / (17/1024)
    6: 55.854545,  # stretch_l_cornerlip, + left, MW: 8.3 goes 3.0 left → 3.0 / (55/1024)
    7: 46.545455,  # stretch_r_cornerlip, + right, MW: 8.4 goes 2.5 right → 2.5 / (55/1024)
    8: -48.188235,  # lower_t_lip_lm, + down, MNS: 8.5 goes 0.8 up → -0.8 / (17/1024)
    9: 72.282353,  # lower_t_lip_rm, + down, MNS: 8.6 goes 1.2 down → 1.2 / (17/1024)
    10: -240.941176,  # raise_b_lip_lm, + up, MNS: 8.7 goes 4.0 down → -4.0 / (17/1024)
    11: -204.8,  # raise_b_lip_rm, + up, MNS: 8.8 goes 3.4 down → -3.4 / (17/1024)
    12: 120.470588,  # raise_l_cornerlip, + up, MNS: 8.3 goes 2.0 up → 2.0 / (17/1024)
    13: -60.235294,  # raise_r_cornerlip, + up, MNS: 8.4 goes 1.0 down → -1.0 / (17/1024)
    15: -11.170909,  # shift_jaw, + right, MW: 2.1 goes 0.6 left → -0.6 / (55/1024)
    31: 72.817778,  # raise_l_i_eyebrow, + up, ENS: 4.1 goes 3.2 up → 3.2 / (45/1024)
    32: 45.511111,  # raise_r_i_eyebrow: 4.2 goes 2.0 up → 2.0 / (45/1024)
    33: 61.44,  # raise_l_m_eyebrow: 4.3, 2.7 up → 2.7 / (45/1024)
    34: -40.96,  # raise_r_m_eyebrow: 4.4, 1.8 down → -1.8 / (45/1024)
    35: 30.72,  # raise_l_o_eyebrow: 4.5, 1.35 up → 1.35 / (45/1024)
    36: 20.48,  # raise_r_o_eyebrow: 4.6, 0.9 up → 0.9 / (45/1024)
    37: 16.0,  # squeeze_l_eyebrow, + right, ES: 4.1 goes 1.0 right → 1.0 / (64/1024)
    38: 8.0,  # squeeze_r_eyebrow, + left, ES: 4.2 goes 0.5 left → 0.5 / (64/1024)
    39: 12.0,  # puff_l_cheek, + left, ES: 5.1 goes 0.75 left → 0.75 / (64/1024)
    40: -8.0,  # puff_r_cheek, + right, ES: 5.2 goes 0.5 left → -0.5 / (64/1024)
    41: 40.96,  # lift_l_cheek, + up, ENS, unidirectional: 5.1 goes 1.8 up → 1.8 / (45/1024)
    42: 0.0,  # lift_r_cheek, unidirectional: 5.2 goes 0.9 down → -20.48, clipped at 0
    63: 20.48,  # raise_nose, + up, ENS: 9.3 goes 0.9 up → 0.9 / (45/1024)
    64: 10.24,  # bend_nose, + right, ENS: 9.3 goes 0.45 right → 0.45 / (45/1024)
}
# The outer-lip FAPs 51-60 move the same outer-lip points as 4-13 (markers carry no inner lip).
HAND |= {n + 47: HAND[n] for n in range(4, 14)}
# Frame 1 moves every marker by -0.5 × frame 0's move: bidirectional FAPs are -0.5 × frame 0's;
# of the unidirectional ones 3 and 41 now go negative and are clipped at 0, and the right cheek
# rises 0.45 mm: FAP 42 = 0.45 / (45/1024) = 10.24.
HAND_1 = {n: -0.5 * v for n, v in HAND.items()} | {3: 0.0, 41: 0.0, 42: 10.24}
UNIDIRECTIONAL = (3, 41, 42)
#: Each FAP's unit (FAP.md's table).
UNIT = (
    {n: "MNS" for n in (3, 4, 5, 8, 9, 10, 11, 12, 13)}
    | {n: "MW" for n in (6, 7, 15)}
    | {n: "ENS" for n in (31, 32, 33, 34, 35, 36, 41, 42, 63, 64)}
    | {n: "ES" for n in (37, 38, 39, 40)}
)
UNIT |= {n + 47: UNIT[n] for n in range(4, 14)}

# Head pose of frame 0: yaw 10° toward the subject's left, pitch -5° (nodding up), roll 3°
# toward the subject's right; frame 1 is -0.5 × that. FAPs in AU = 1e-5 rad.
YPR_DEG = np.array([[10.0, -5.0, 3.0], [-5.0, 2.5, -1.5]])
HEAD_HAND = {48: -8726.646, 49: 17453.293, 50: 5235.988}  # -5°, 10°, 3° in 1e-5 rad
HEAD_HAND_1 = {n: -0.5 * v for n, v in HEAD_HAND.items()}


def displacements(dims: int = 3, moves: dict = MOVES) -> np.ndarray:
    """(2, n, dims) displacements, frames 0 and 1; in 3-D every marker also moves 2 mm forward
    (no FAP here looks at z)."""
    d = np.zeros((2, len(LAYOUT), 3))
    for name, (dx, dy) in moves.items():
        d[0, LAYOUT.index(name)] = (dx, dy, 2.0)
    d[1] = -0.5 * d[0]
    return d[:, :, :dims]


def off_by_hand(numbers, values, hand=(HAND, HAND_1), atol=1e-5) -> list[int]:
    """The FAPs among `numbers` whose (2, K) `values` are not the hand values of frames 0, 1."""
    return [
        int(n)
        for j, n in enumerate(numbers)
        if not all(abs(values[k, j] - hand[k][int(n)]) <= atol for k in (0, 1))
    ]


def processing_route(layout=LAYOUT, profile=None):
    faps, values = faps_from_displacements(displacements(2), layout, profile or FapuProfile())
    return [f.number for f in faps], values


def truth_route(layout=LAYOUT, fapu_mm=DEFAULT_MM):
    return truefaps.displacement_faps(displacements(3), layout, fapu_mm)


@pytest.mark.parametrize("route", [processing_route, truth_route])
def test_displacement_faps_are_the_hand_values(route):
    numbers, values = route()
    assert sorted(numbers) == sorted(HAND)  # every FAP the layout drives has a hand value
    assert off_by_hand(numbers, values) == []


def test_head_faps_from_yaw_pitch_roll_are_the_hand_values():
    values = head_faps(YPR_DEG)  # processing's route: (yaw, pitch, roll) → FAPs 48, 49, 50
    assert off_by_hand([48, 49, 50], values, (HEAD_HAND, HEAD_HAND_1), atol=1e-3) == []


def _about_y(deg):  # turns the face (+z) toward the subject's left (+x)
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _about_x(deg):  # turns the face (+z) down (-y)
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _about_z(deg):  # tips the top of the head (+y) toward the subject's right (-x)
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


# Head → camera axes for a camera facing the subject: x stays, y and z flip (OpenCV's y down,
# z away from the camera).
TO_CAMERA = np.diag([1.0, -1.0, -1.0])


def test_head_rotation_faps_from_the_rotation_are_the_hand_values():
    assert _about_y(10)[:, 2][0] > 0 and _about_x(10)[:, 2][1] < 0 and _about_z(10)[:, 1][0] < 0
    single = [
        (_about_y(10.0), {48: 0.0, 49: 17453.293, 50: 0.0}),
        (_about_x(-5.0), {48: -8726.646, 49: 0.0, 50: 0.0}),
        (_about_z(3.0), {48: 0.0, 49: 0.0, 50: 5235.988}),
        (_about_y(10.0) @ _about_x(-5.0) @ _about_z(3.0), HEAD_HAND),  # yaw, then pitch, roll
    ]
    for r, hand in single:
        got = truefaps.head_rotation_faps((TO_CAMERA @ r)[None], TO_CAMERA)
        assert_allclose(got[0], [hand[48], hand[49], hand[50]], atol=1e-3)
    # The synthetic head turns by the same rotations in the same order.
    assert_allclose(
        rotation_matrix(YPR_DEG[0]), _about_y(10.0) @ _about_x(-5.0) @ _about_z(3.0), atol=1e-12
    )
    # Relative to a neutral face that is not head-on, too.
    neutral = TO_CAMERA @ _about_y(-20.0)
    moved = neutral @ _about_y(10.0) @ _about_x(-5.0) @ _about_z(3.0)
    got = truefaps.head_rotation_faps(moved[None], neutral)[0]
    assert_allclose(got, [HEAD_HAND[48], HEAD_HAND[49], HEAD_HAND[50]], atol=1e-3)


# The other subject: eyes 60 mm apart, eye to nose 50, nose to mouth 20, and a 60 mm mouth
# (lip corners at x = ±30, measured from the neutral markers).
OTHER_MM = {"es0_mm": 60.0, "ens0_mm": 50.0, "mns0_mm": 20.0, "mw0_mm": 60.0}
OTHER_HAND = {
    3: 409.6,  # 8.0 / (20/1024)
    6: 51.2,  # 3.0 / (60/1024)
    31: 65.536,  # 3.2 / (50/1024)
    37: 17.066667,  # 1.0 / (60/1024)
}
UNIT_OF = {"ES": "es0_mm", "ENS": "ens0_mm", "MNS": "mns0_mm", "MW": "mw0_mm"}


def _other_subject_neutral():
    neutral = np.array(LAYOUT.xyz_mm[:, :2])
    neutral[LAYOUT.index("lip_corner_l"), 0] = 30.0
    neutral[LAYOUT.index("lip_corner_r"), 0] = -30.0
    return neutral


def test_fapu_comes_from_the_subjects_distances(tmp_path):
    neutral = _other_subject_neutral()
    path = tmp_path / "subject.toml"
    path.write_text("es0_mm = 60.0\nens0_mm = 50.0\nmns0_mm = 20.0\n")
    profile = fapu_profile(LAYOUT, neutral, str(path))  # MW0 from the lip corners
    assert profile.to_dict() == OTHER_MM | {"irisd0_mm": FapuProfile().irisd0_mm}
    assert truefaps.mouth_width_mm(LAYOUT, neutral) == 60.0
    assert fapu_profile(LAYOUT, np.array(LAYOUT.xyz_mm[:, :2]), None).mw0_mm == 55.0
    hand = [
        {n: v * DEFAULT_MM[UNIT_OF[UNIT[n]]] / OTHER_MM[UNIT_OF[UNIT[n]]] for n, v in h.items()}
        for h in (HAND, HAND_1)
    ]
    for n, v in OTHER_HAND.items():
        assert hand[0][n] == pytest.approx(v, abs=1e-5)
    for numbers, values in (processing_route(profile=profile), truth_route(fapu_mm=OTHER_MM)):
        assert off_by_hand(numbers, values, hand) == []
        assert off_by_hand(numbers, values) != []  # and the default FAPU's values differ


def test_take_faps_end_to_end_on_hand_rectified_displacements():
    """The pipeline's own steps, from a rectified take to FAP values, without rendering."""
    n = len(LAYOUT)
    neutral = np.array(LAYOUT.xyz_mm[:, :2])
    rect = Rectified(
        rxy_px=np.zeros((2, n, 2)),
        disp_mm=displacements(2),
        ypr_deg=YPR_DEG,
        shift_mm=np.zeros((2, 3)),
        px_per_mm=1.0,
        depth_mm=np.full(n, np.nan),
        neutral_mm=neutral,
    )
    profile = fapu_profile(LAYOUT, neutral, None)
    numbers, values = take_faps(LAYOUT, rect, profile, RectifyMethod.POSE3D)
    assert numbers == sorted([*HAND, 48, 49, 50])
    hand = (HAND | HEAD_HAND, HAND_1 | HEAD_HAND_1)
    assert off_by_hand(numbers, values, hand, atol=1e-3) == []
    numbers, values = take_faps(LAYOUT, rect, profile, RectifyMethod.SQUARE)
    assert numbers == sorted(HAND) and off_by_hand(numbers, values) == []


def test_hand_values_tell_sign_unit_and_side_apart():
    """A flipped sign, another FAPU or the other side's point gives another number."""
    assert sorted(UNIT) == sorted(HAND)
    for n in HAND:
        frames = (HAND[n], HAND_1[n])
        if n in UNIDIRECTIONAL:
            raw = -20.48 if n == 42 else HAND[n]  # frame 0 before clipping; frame 1 is -0.5 ×
            flipped = (max(-raw, 0.0), max(0.5 * raw, 0.0))
        else:
            flipped = (-HAND[n], -HAND_1[n])
        assert max(abs(a - b) for a, b in zip(frames, flipped, strict=True)) > 1.0, n
        for other in UNIT_OF.values():
            if other != UNIT_OF[UNIT[n]]:
                ratio = DEFAULT_MM[UNIT_OF[UNIT[n]]] / DEFAULT_MM[other]
                assert max(abs(v * ratio - v) for v in frames) > 0.1, (n, other)
        assert max(abs(v * 1024 / 1000 - v) for v in frames) > 0.1, n  # a FAPU of /1000
    pairs = [(6, 7), (8, 9), (10, 11), (12, 13), (31, 32), (33, 34), (35, 36), (37, 38)]
    pairs += [(39, 40), (41, 42), (53, 54), (55, 56), (57, 58), (59, 60), (3, 15), (63, 64)]
    for a, b in pairs:
        assert abs(HAND[a] - HAND[b]) > 1.0 and abs(HAND_1[a] - HAND_1[b]) > 1.0, (a, b)


def _fap_with(number, **changes):
    return tuple(replace(f, **changes) if f.number == number else f for f in facecap.fap.FAP_TABLE)


def _truth_with(number, **changes):
    return tuple(f._replace(**changes) if f.number == number else f for f in truefaps.TABLE)


@pytest.mark.parametrize(
    "table,caught",
    [
        (_fap_with(7, sign=1), [7]),  # stretch_r_cornerlip + toward the left
        (_fap_with(37, sign=1), [37]),  # squeeze_l_eyebrow + toward the left
        (_fap_with(31, unit=Fapu.MNS), [31]),
        (_fap_with(6, fp="8.4"), [6]),  # the other corner
        (_fap_with(42, unidirectional=False), [42]),
    ],
)
def test_a_wrong_sign_unit_or_point_in_processing_is_caught(monkeypatch, table, caught):
    monkeypatch.setattr(facecap.fap, "FAP_TABLE", table)
    assert off_by_hand(*processing_route()) == caught


def test_a_wrong_fapu_rule_or_derived_point_in_processing_is_caught(monkeypatch):
    chin_l_only = replace(LAYOUT, derived_points={"2.1": ("chin_l",)})
    assert off_by_hand(*processing_route(chin_l_only)) == [3, 15]
    unit_mm = FapuProfile.unit_mm
    monkeypatch.setattr(FapuProfile, "unit_mm", lambda self, u: unit_mm(self, u) * 1024 / 1000)
    assert off_by_hand(*processing_route()) == sorted(HAND)


@pytest.mark.parametrize(
    "target,value,caught",
    [
        ("TABLE", _truth_with(7, positive="left"), [7]),
        ("TABLE", _truth_with(31, unit="MNS"), [31]),
        ("TABLE", _truth_with(6, marker_point="8.4"), [6]),
        ("TABLE", _truth_with(42, unidirectional=False), [42]),
        ("TABLE", _truth_with(37, positive="left"), [37]),
        ("FAPU_DIVISOR", 1000.0, sorted(HAND)),
        ("DIRECTION", truefaps.DIRECTION | {"right": (0, 1.0)}, [7, 15, 37, 40, 54, 64]),
    ],
)
def test_a_wrong_sign_unit_or_point_in_the_truth_is_caught(monkeypatch, target, value, caught):
    monkeypatch.setattr(truefaps, target, value)
    assert off_by_hand(*truth_route()) == caught


def test_truth_chin_and_brow_rederived_by_hand_from_its_own_arrays():
    """A third route on a real synthetic take: FAP = displacement / (distance / 1024)."""
    truth = SynthTake("mixed", SynthParams(seconds=3.0, seed=5)).truth()
    fapu, disp = truth.meta["fapu_mm"], truth.disp_mm
    i = {n: k for k, n in enumerate(truth.meta["marker_names"])}
    chin_y = (disp[:, i["chin_l"], 1] + disp[:, i["chin_r"], 1]) / 2
    assert_allclose(truth.fap(3), np.maximum(-chin_y, 0) * 1024 / fapu["mns0_mm"], atol=1e-9)
    brow_y = disp[:, i["brow_r_inner"], 1]
    assert_allclose(truth.fap(32), brow_y * 1024 / fapu["ens0_mm"], atol=1e-9)
    corner_x = disp[:, i["lip_corner_r"], 0]
    assert_allclose(truth.fap(7), -corner_x * 1024 / fapu["mw0_mm"], atol=1e-9)
    for number, column in ((48, 1), (49, 0), (50, 2)):
        au = np.radians(truth.head_ypr_deg[:, column]) * 1e5
        assert_allclose(truth.fap(number), au, atol=1e-6)
    assert np.ptp(truth.fap(3)) > 100 and np.ptp(truth.fap(49)) > 10_000  # they do move


def test_both_routes_agree_on_a_synthetic_take():
    """Processing's formulas applied to the truth's own displacements give the truth's FAPs."""
    take = SynthTake("mixed", SynthParams(seconds=3.0, seed=5))
    truth = take.truth()
    assert take.face.fapu.mw0_mm == truefaps.mouth_width_mm(take.layout, take.face.neutral_mm)
    faps, values = faps_from_displacements(
        truth.disp_mm, take.layout, FapuProfile.from_dict(truth.meta["fapu_mm"])
    )
    numbers = [f.number for f in faps] + [48, 49, 50]
    values = np.concatenate([values, head_faps(truth.head_ypr_deg)], axis=1)
    assert sorted(numbers) == truth.fap_numbers.tolist()
    for j, n in enumerate(numbers):
        assert_allclose(truth.fap(n), values[:, j], atol=1e-6, err_msg=str(n))


@pytest.mark.parametrize(
    "lost,unknown",
    [
        ("brow_r_outer", [36]),  # 4.6
        ("chin_l", [3, 15]),  # half of the chin bottom 2.1: the point is unknown
        ("lip_corner_r", [7, 13, 54, 60]),  # 8.4
    ],
)
@pytest.mark.parametrize("dims", [2, 3])
def test_a_lost_marker_leaves_only_its_own_faps_unknown(lost, unknown, dims):
    """The tracker gives a lost marker NaN; only the FAPs of its point become NaN."""
    disp = displacements(dims)
    disp[0, LAYOUT.index(lost)] = np.nan
    faps, processing = faps_from_displacements(disp[..., :2], LAYOUT, FapuProfile())
    truth = truefaps.displacement_faps(disp, LAYOUT, DEFAULT_MM)
    for numbers, values in (([f.number for f in faps], processing), truth):
        assert [n for j, n in enumerate(numbers) if np.isnan(values[0, j])] == unknown
        assert not np.isnan(values[1]).any()
        known = [j for j, n in enumerate(numbers) if n not in unknown]
        assert off_by_hand([numbers[j] for j in known], values[:, known]) == []
