"""The rendering extra: stick-figure strips, animations, and the paper's figures.

Oracles: the library's own forward kinematics for the drawn points; pixel geometry of toy poses
whose projection is known by hand (bone lengths in pixels give the scale on each axis, and the
side of the image each limb lands on gives the view's orientation); imageio reading back what
was written; the input arrays for the plotted lines.
"""

from __future__ import annotations

import subprocess
import sys
from types import SimpleNamespace

import imageio.v3 as iio
import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from scipy.spatial.transform import Rotation

from jaxgait import Motion, Skeleton
from jaxgait.errors import ConfigurationError, ShapeError
from jaxgait.internal import (
    CENTRE_COLOR,
    LEFT_COLOR,
    RIGHT_COLOR,
    limb_side,
    world_points,
    write_gif,
)
from jaxgait.internal import MARGINS as _MARGINS
from jaxgait.render import (
    joint_steps,
    mp4_writer,
    plot_speed_vs_interp,
    plot_steps_comparison,
    plot_strips,
    render_frames,
    render_strip,
    save_animation,
    save_speed_vs_interp,
    save_steps_comparison,
    save_strip,
    stick_figure,
)


def rgb(hex_colour: str) -> np.ndarray:
    return np.array([int(hex_colour[i : i + 2], 16) for i in (1, 3, 5)])


def colour_mask(image: np.ndarray, hex_colour: str, tol: int = 40) -> np.ndarray:
    """Pixels within ``tol`` (per channel) of a colour."""
    return np.all(np.abs(image.astype(int) - rgb(hex_colour)) <= tol, axis=-1)


def walker(n_frames: int = 60, fps: float = 30.0, speed: float = 1.2, cadence: float = 1.8):
    """A small walking-like motion (18 joints, End Sites) and its [left, right] contacts."""
    names = ["Hips", "Spine", "Neck", "Head",
             "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToe",
             "RightUpLeg", "RightLeg", "RightFoot", "RightToe",
             "LeftArm", "LeftForeArm", "LeftHand", "RightArm", "RightForeArm", "RightHand"]
    parents = [-1, 0, 1, 2, 0, 4, 5, 6, 0, 8, 9, 10, 2, 12, 13, 2, 15, 16]
    offsets = np.array([
        [0, 0, 0], [0, .25, 0], [0, .25, 0], [0, .1, 0],
        [.1, -.05, 0], [0, -.42, 0], [0, -.42, 0], [0, -.05, .12],
        [-.1, -.05, 0], [0, -.42, 0], [0, -.42, 0], [0, -.05, .12],
        [.18, 0, 0], [0, -.28, 0], [0, -.25, 0], [-.18, 0, 0], [0, -.28, 0], [0, -.25, 0],
    ])
    skeleton = Skeleton(
        tuple(names), tuple(parents), offsets, end_site_parents=(3, 7, 11, 14, 17),
        end_site_offsets=np.array([[0, .18, 0], [0, 0, .06], [0, 0, .06], [0, -.08, 0],
                                   [0, -.08, 0]]),
    )
    t = np.arange(n_frames) / fps
    phase = np.pi * cadence * t
    rot = np.zeros((n_frames, 18, 3))
    for hip, offset in ((4, 0.0), (8, np.pi)):
        rot[:, hip, 0] = -0.4 * np.sin(phase + offset)
        rot[:, hip + 1, 0] = 0.7 * np.clip(np.sin(phase + offset + 1.2), 0, None)
    for arm, offset in ((12, np.pi), (15, 0.0)):
        rot[:, arm, 0] = -0.35 * np.sin(phase + offset)
        rot[:, arm + 1, 0] = -0.3
    root = np.stack([np.zeros_like(t), 0.93 + 0.02 * np.cos(2 * phase), speed * t], axis=1)
    contacts = np.stack([np.sin(phase) < 0.3, np.sin(phase + np.pi) < 0.3], axis=1)
    return Motion(skeleton, fps, root, rot), contacts


def toy_pose(axis: int = 2, n_frames: int = 1) -> Motion:
    """Static pose: a 1 m trunk straight up, a 0.5 m left bone along +axis, a 0.5 m right bone
    along -axis, all from a root 1 m up (the lowest points, so the ground line is at 1 m)."""
    off = np.zeros((4, 3))
    off[1, 1] = 1.0
    off[2, axis] = 0.5
    off[3, axis] = -0.5
    skeleton = Skeleton(("Root", "Spine", "LeftArm", "RightArm"), (-1, 0, 0, 0), off)
    root = np.tile([0.0, 1.0, 0.0], (n_frames, 1))
    return Motion(skeleton, 30.0, root, np.zeros((n_frames, 4, 3)))


def axes_region(image: np.ndarray) -> np.ndarray:
    """The inside of a strip's axes (no title, legend, ticks or spines)."""
    left, right, bottom, top = _MARGINS
    return image[top + 2 : image.shape[0] - bottom - 2, left + 2 : image.shape[1] - right - 2]


def extent(mask: np.ndarray) -> tuple[int, int, int, int]:
    rows, cols = np.nonzero(mask)
    return rows.min(), rows.max(), cols.min(), cols.max()


# --- the core library stays free of matplotlib ----------------------------------------------


def test_import_jaxgait_does_not_import_matplotlib():
    code = (
        "import sys, jaxgait; "
        "bad = [m for m in ('matplotlib', 'imageio', 'jaxgait.render') if m in sys.modules]; "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr


# --- geometry -------------------------------------------------------------------------------


def numpy_world_points(motion: Motion) -> np.ndarray:
    """Independent FK: a frame-by-frame, joint-by-joint loop with scipy's rotation vectors."""
    skel = motion.skeleton
    out = []
    for t in range(motion.n_frames):
        local = Rotation.from_rotvec(motion.rotations[t]).as_matrix()
        rot_w, pos_w = [], []
        for j, p in enumerate(skel.parents):
            if p < 0:
                rot_w.append(local[j])
                pos_w.append(motion.root_positions[t])
            else:
                rot_w.append(rot_w[p] @ local[j])
                pos_w.append(pos_w[p] + rot_w[p] @ skel.offsets[j])
        ends = [pos_w[p] + rot_w[p] @ o
                for p, o in zip(skel.end_site_parents, skel.end_site_offsets)]
        out.append(np.array(pos_w + ends))
    return np.array(out)


def test_world_points_match_forward_kinematics():
    motion, _ = walker(37)  # not a power of two: exercises the frame padding
    np.testing.assert_allclose(world_points(motion), numpy_world_points(motion), atol=1e-12)


def test_limb_side_from_names():
    for name in ("LeftArm", "left_hand", "Foot_L", "hand.l", "LHip", "L_Knee", "mixamorig:LeftLeg"):
        assert limb_side(name) == 0, name
    for name in ("RightArm", "right_hand", "Foot_R", "hand.r", "RHip", "R_Knee"):
        assert limb_side(name) == 1, name
    for name in ("Hips", "Spine", "Head", "Root", "LowerBack", "Neck", "joint_Root"):
        assert limb_side(name) == 2, name


def test_stick_figure_sides_feet_and_head():
    motion, _ = walker(8)
    stick = stick_figure(motion)
    names = motion.skeleton.names
    n_joints = len(names)
    for side, word in ((0, "Left"), (1, "Right")):
        feet = stick.feet[side]
        assert all(i >= n_joints or word in names[i] for i in feet)
        assert any(i < n_joints and "Foot" in names[i] for i in feet)
    # the head circle replaces the head-top bone and sits between Head and its End Site
    head_top = n_joints + 0
    assert not np.any(stick.bones[:, 1] == head_top)
    np.testing.assert_allclose(stick.head, 0.5 * (stick.points[:, 3] + stick.points[:, head_top]))
    np.testing.assert_allclose(stick.head_radius, 0.09)
    # the lowest foot point is the lowest point of that side
    low = stick.foot_points()
    left_pts = stick.points[:, stick.feet[0]]
    np.testing.assert_allclose(low[:, 0, 1], left_pts[..., 1].min(axis=1))


# --- strips ---------------------------------------------------------------------------------


def test_render_strip_shape_dtype_and_colours():
    motion, contacts = walker(60)
    full = render_strip(motion, every=3, contacts=contacts, height=300)
    assert full.dtype == np.uint8 and full.ndim == 3 and full.shape[0] == 300
    assert full.shape[2] == 3
    # a 2 s walk at 1.2 m/s is wider than tall at equal scale
    assert full.shape[1] > full.shape[0]
    image = axes_region(full)
    left, right = colour_mask(image, LEFT_COLOR), colour_mask(image, RIGHT_COLOR)
    assert left.sum() > 500 and right.sum() > 500
    # the limbs spread along the walk: from the first pose to the last
    _, _, c0, c1 = extent(left)
    assert c1 - c0 > 0.6 * image.shape[1]
    # the head rims (dark) are above every limb pixel; feet reach the bottom quarter
    dark = colour_mask(image, CENTRE_COLOR, tol=25)
    assert extent(dark)[0] < min(extent(left)[0], extent(right)[0])
    assert extent(left)[1] > 0.75 * image.shape[0]


def test_strip_side_view_scale_and_orientation():
    # side view: left bone along +Z goes right, right bone along -Z goes left, trunk up;
    # equal aspect: the 0.5 m bones are half as long in pixels as the 1 m trunk.
    image = axes_region(render_strip(toy_pose(axis=2), contacts=False, linewidth=3, alpha=1.0,
                                     height=400))
    left, right = colour_mask(image, LEFT_COLOR), colour_mask(image, RIGHT_COLOR)
    trunk = colour_mask(image, CENTRE_COLOR, tol=25)
    lr0, lr1, lc0, lc1 = extent(left)
    rr0, rr1, rc0, rc1 = extent(right)
    tr0, tr1, tc0, tc1 = extent(trunk)
    assert lc0 > rc1  # left limb right of the right limb
    assert lr1 - lr0 < 6 and rr1 - rr0 < 6  # horizontal bones
    assert tc1 - tc0 < 6  # vertical trunk
    trunk_px = tr1 - tr0
    assert trunk_px > 150
    np.testing.assert_allclose((lc1 - lc0) / trunk_px, 0.5, atol=0.04)
    np.testing.assert_allclose((rc1 - rc0) / trunk_px, 0.5, atol=0.04)
    assert tr1 <= lr1 + 4  # the trunk starts at the root, where the arms are


def test_strip_front_and_top_view_orientation():
    # front view (seen from ahead): the walker's left (+X) is on the image's right
    image = axes_region(render_strip(toy_pose(axis=0), view="front", contacts=False,
                                     linewidth=3, alpha=1.0))
    assert extent(colour_mask(image, LEFT_COLOR))[2] > extent(colour_mask(image, RIGHT_COLOR))[3]
    # top view: +X is up in the image, so the left bone is above the right one
    image = axes_region(render_strip(toy_pose(axis=0), view="top", contacts=False,
                                     linewidth=3, alpha=1.0))
    assert extent(colour_mask(image, LEFT_COLOR))[1] < extent(colour_mask(image, RIGHT_COLOR))[0]


def test_strip_marks_foot_contacts():
    motion, contacts = walker(60)
    marked = axes_region(render_strip(motion, contacts=contacts))
    plain = axes_region(render_strip(motion, contacts=False))
    assert marked.shape == plain.shape
    low = slice(int(0.8 * marked.shape[0]), None)  # the ground band

    def tinted(image, side):  # bluish (left) or reddish (right) pixels, any shade
        im = image.astype(int)
        diff = im[..., 2] - im[..., 0]
        return (diff > 40) if side == 0 else (diff < -40)

    for side in (0, 1):
        # stance bars on the ground and marker rims add tinted pixels near the ground
        assert tinted(marked[low], side).sum() > tinted(plain[low], side).sum() + 300
    # no contacts at all: nothing is marked, the picture equals the plain one
    none = axes_region(render_strip(motion, contacts=np.zeros((motion.n_frames, 2), bool)))
    np.testing.assert_array_equal(none, plain)


def test_strip_rejects_bad_arguments(tmp_path):
    motion, contacts = walker(10)
    with pytest.raises(ConfigurationError, match="view"):
        render_strip(motion, view="above", contacts=False)
    with pytest.raises(ShapeError, match="contacts"):
        render_strip(motion, contacts=contacts[:5])
    with pytest.raises(ConfigurationError, match="every"):
        render_strip(motion, every=0, contacts=False)
    with pytest.raises(ConfigurationError, match="does not exist"):
        save_strip(tmp_path / "missing" / "a.png", motion, contacts=False)


def test_save_strip_writes_png_atomically(tmp_path):
    motion, contacts = walker(20)
    path = save_strip(tmp_path / "strip.png", motion, contacts=contacts)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    np.testing.assert_array_equal(iio.imread(path)[..., :3],
                                  render_strip(motion, contacts=contacts))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["strip.png"]


def test_plot_strips_share_one_scale():
    slow, c_slow = walker(40, speed=0.8)
    fast, c_fast = walker(40, speed=1.6)
    fig = plot_strips([slow, fast], titles=["slow", "fast"], contacts=[c_slow, c_fast],
                      title="two walks")
    FigureCanvasAgg(fig).draw()  # applies the aspect constraints
    axes = fig.axes
    assert len(axes) == 2
    np.testing.assert_allclose(axes[0].get_xlim(), axes[1].get_xlim())
    np.testing.assert_allclose(axes[0].get_ylim(), axes[1].get_ylim())
    for ax in axes:  # pixels per metre equal on both axes
        box = ax.get_window_extent()
        (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
        np.testing.assert_allclose(box.width / (x1 - x0), box.height / (y1 - y0), rtol=0.02)


# --- animations -----------------------------------------------------------------------------


def test_render_frames_shape_and_follow_camera():
    motion, contacts = walker(90)
    frames = render_frames(motion, every=4, contacts=contacts, size=(320, 240))
    assert frames.shape == (23, 240, 320, 3) and frames.dtype == np.uint8
    assert not np.array_equal(frames[0], frames[-1])

    def head_column(frame):
        dark = colour_mask(frame, CENTRE_COLOR, tol=25)
        dark[:40] = False  # title and clock
        return np.nonzero(dark)[1].mean()

    fixed = render_frames(motion, every=44, contacts=contacts, size=(320, 240), follow=False)
    follow = render_frames(motion, every=44, contacts=contacts, size=(320, 240), follow=True)
    # a fixed camera sees the walker move right; a following one keeps it in place
    assert head_column(fixed[-1]) - head_column(fixed[0]) > 60
    assert abs(head_column(follow[-1]) - head_column(follow[0])) < 12


def test_save_animation_gif(tmp_path):
    motion, contacts = walker(30)
    path = save_animation(tmp_path / "walk.gif", motion, every=2, contacts=contacts,
                          size=(200, 150))
    assert path.read_bytes()[:6] == b"GIF89a"
    frames = iio.imread(path, index=None)
    assert frames.shape[:3] == (15, 150, 200)
    # real time: 30 fps every 2nd frame = 15 fps, GIF delays are centiseconds (7 -> 70 ms)
    assert iio.immeta(path, index=0)["duration"] == 70
    assert sorted(p.name for p in tmp_path.iterdir()) == ["walk.gif"]


def test_gif_palette_keeps_the_drawing_colours(tmp_path):
    motion, contacts = walker(20)
    frames = render_frames(motion, contacts=contacts, size=(240, 180))
    write_gif(tmp_path / "a.gif", frames, duration_ms=30)
    back = iio.imread(tmp_path / "a.gif", index=None)[..., :3]
    assert back.shape == frames.shape
    # the drawing's own colours come back exactly, the antialiased blends nearly so
    for colour in ("#FFFFFF", LEFT_COLOR, RIGHT_COLOR, CENTRE_COLOR):
        exact = np.all(frames == rgb(colour), axis=-1)
        assert exact.sum() > 100
        np.testing.assert_array_equal(back[exact], frames[exact])
    assert np.abs(back.astype(int) - frames).mean() < 1.0


def test_save_animation_mp4_or_clear_message(tmp_path):
    motion, contacts = walker(12)
    target = tmp_path / "walk.mp4"
    if mp4_writer() is None:
        with pytest.raises(ConfigurationError, match="imageio-ffmpeg"):
            save_animation(target, motion, contacts=contacts, size=(160, 120))
        assert not target.exists()
    else:
        save_animation(target, motion, contacts=contacts, size=(160, 120))
        assert iio.imread(target, index=None).shape[0] == 12
    with pytest.raises(ConfigurationError, match=".gif or .mp4"):
        save_animation(tmp_path / "walk.avi", motion, contacts=contacts)


# --- figures --------------------------------------------------------------------------------


def test_plot_steps_comparison_lines(rng):
    orig = [rng.normal(size=(n, 3)) for n in (30, 33, 28)]
    synth = [rng.normal(size=(n, 3)) for n in (31, 29)]
    fig = plot_steps_comparison(orig, synth, channel_names=("x", "y", "z"))
    axes = fig.axes
    assert len(axes) == 3
    for ch, ax in enumerate(axes):
        lines = ax.get_lines()
        assert len(lines) == 5
        for line, step in zip(lines, orig + synth):
            np.testing.assert_array_equal(line.get_ydata(), step[:, ch])
            np.testing.assert_array_equal(line.get_xdata(), np.arange(len(step)))
        assert {line.get_color() for line in lines[:3]} == {"0.65"}
        assert {line.get_color() for line in lines[3:]} == {"black"}
    # one column per group
    fig = plot_steps_comparison({"slow": orig, "fast": orig[:1]},
                                {"slow": synth[:1], "fast": synth}, channel_names="xyz")
    assert len(fig.axes) == 6
    assert [len(ax.get_lines()) for ax in fig.axes] == [4, 3] * 3
    with pytest.raises(ShapeError):
        plot_steps_comparison([np.zeros((5, 3))], [np.zeros((5, 2))])


def test_plot_speed_vs_interp_and_save(tmp_path):
    interps = np.array([2.0, -1.0, 0.0, 0.5, 1.0])
    speeds = np.array([[1.9, 0.5, 0.9, 1.1, 1.4], [2.0, 0.6, 1.0, 1.2, 1.5]])
    fig = plot_speed_vs_interp(interps, speeds, labels=["subject 1", "subject 2"])
    lines = fig.axes[0].get_lines()
    assert len(lines) == 2
    order = np.argsort(interps)
    for line, s in zip(lines, speeds):
        np.testing.assert_array_equal(line.get_xdata(), interps[order])
        np.testing.assert_array_equal(line.get_ydata(), s[order])
    assert len(plot_speed_vs_interp(interps, speeds[0]).axes[0].get_lines()) == 1
    with pytest.raises(ShapeError):
        plot_speed_vs_interp(interps, speeds[:, :3])
    path = save_speed_vs_interp(tmp_path / "speed.png", interps, speeds)
    assert path.read_bytes()[:4] == b"\x89PNG"
    path = save_steps_comparison(tmp_path / "steps.svg", [np.zeros(4)], [np.ones(5)])
    assert b"<svg" in path.read_bytes()[:400]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["speed.png", "steps.svg"]


def test_joint_steps_cuts_by_segmentation():
    motion, _ = walker(40)
    steps = SimpleNamespace(boundaries=np.array([0, 10, 22, 31, 40]),
                            labels=("start_right", "left", "right", "stop_left"))
    cut = joint_steps(motion, steps, "LeftUpLeg", labels=("left", "stop_left"))
    j = motion.skeleton.index("LeftUpLeg")
    assert len(cut) == 2
    np.testing.assert_array_equal(cut[0], motion.rotations[10:22, j])
    np.testing.assert_array_equal(cut[1], motion.rotations[31:40, j])


def test_default_contacts_follow_the_library():
    from jaxgait import foot_contacts

    motion, _ = walker(30)
    stick_only = render_strip(motion, contacts=False)
    auto = render_strip(motion)
    detected = np.asarray(foot_contacts(motion))
    assert detected.any()  # a walk has contacts: the comparison below can fail
    np.testing.assert_array_equal(auto, render_strip(motion, contacts=detected))
    assert not np.array_equal(auto, stick_only)


@pytest.mark.realdata
def test_render_real_take(bandai_dir):
    from jaxgait.io.bvh import read_bvh

    motion = read_bvh(sorted((bandai_dir / "dataset-2").glob("*walk_normal*.bvh"))[0])
    walk = motion.slice(60, 120)
    stick = stick_figure(walk)
    np.testing.assert_allclose(stick.trajectory, walk.root_positions, atol=1e-12)
    # an adult in metres: the highest point (the Head End Site) 1.2-2.0 m above the lowest
    assert 1.2 < stick.points[..., 1].max() - stick.ground < 2.0
    image = axes_region(render_strip(walk, every=3, contacts=False))
    assert colour_mask(image, LEFT_COLOR).sum() > 500
    assert colour_mask(image, RIGHT_COLOR).sum() > 500
    frames = render_frames(walk, every=20, contacts=False, size=(320, 240))
    assert frames.shape == (3, 240, 320, 3)


def test_synthetic_walk_contacts_sit_on_the_ground():
    import jax

    from jaxgait import synthetic_take

    motion, steps = synthetic_take(0, "normal", n_steps=4, key=jax.random.key(0))
    stick = stick_figure(motion)
    contacts = np.asarray(steps.contacts, bool)
    low = stick.foot_points()[..., 1] - stick.ground  # (frames, 2) lowest foot point height
    # the feet marked in contact are the feet on the ground, the swinging ones are higher
    assert abs(np.median(low[contacts])) < 0.01
    assert np.all(np.abs(low[contacts]) < 0.05)
    assert np.percentile(low[~contacts], 90) > 0.05
    image = axes_region(render_strip(motion, every=3, contacts=contacts))
    assert colour_mask(image, LEFT_COLOR).sum() > 500
    assert colour_mask(image, RIGHT_COLOR).sum() > 500
    frames = render_frames(motion, every=10, contacts=contacts, size=(320, 240))
    assert frames.shape == (-(-motion.n_frames // 10), 240, 320, 3)


def test_renderers_take_a_synthesized_walk_with_its_own_steps():
    """A SynthesizedWalk is drawn with the stance feet its steps name (nothing re-detected)."""
    import jax

    from jaxgait import SynthesizedWalk, foot_contacts, synthetic_take
    from jaxgait.render import plot_joint_curves

    motion, steps = synthetic_take(0, "normal", n_steps=6, key=jax.random.key(0))
    walk = SynthesizedWalk(motion, np.asarray(steps.boundaries), tuple(steps.labels),
                           np.ones(5 * len(steps.labels)), 1.0, np.zeros(len(steps.labels)))
    own = np.asarray(walk.steps.contacts)
    detected = np.asarray(foot_contacts(motion))
    assert not np.array_equal(own, detected)  # double support: the two can be told apart
    strip = render_strip(walk, every=3)
    np.testing.assert_array_equal(strip, render_strip(motion, every=3, contacts=own))
    assert not np.array_equal(strip, render_strip(motion, every=3, contacts=detected))
    frames = render_frames(walk, every=20, size=(320, 240))
    np.testing.assert_array_equal(
        frames, render_frames(motion, every=20, size=(320, 240), contacts=own))
    fig_walk = plot_joint_curves({"normal": walk}, "LeftUpLeg")
    fig_pair = plot_joint_curves({"normal": (walk.motion, walk.steps)}, "LeftUpLeg")
    lines = [[ln.get_ydata() for ln in ax.get_lines()] for ax in fig_walk.axes]
    want = [[ln.get_ydata() for ln in ax.get_lines()] for ax in fig_pair.axes]
    assert sum(map(len, lines)) > 0
    for a, b in zip(lines, want, strict=True):
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, y)
