"""The demo's GIF: frames, size, and the links drawn where the arm's kinematics put them."""

import numpy as np
import pytest

from jaxmpc import arm
from jaxmpc.experiments import animation


def _panels(steps=12):
    """Two synthetic closed loops: angles sweeping inside the paper's box, the second with a
    tube of growing radius around nominal angles offset by 0.01."""
    t = np.linspace(0.0, 1.0, steps + 1)[:, None]
    theta = np.array([2.0, 1.2, 0.6]) + t * np.array([0.5, -0.4, 0.3])
    p = np.asarray(arm.forward_kinematics(theta, arm.paper_params(np.float64)))
    xs = np.concatenate([p, theta], axis=1)
    nominal = xs[:-1] + np.array([0.0, 0.0, 0.01, -0.01, 0.0])
    radius = np.linspace(0.01, 0.05, steps)
    return [
        animation.Panel("ideal", "tab:green", xs, xs[:-1], np.zeros(steps)),
        animation.Panel("smooth (m = 3)", "tab:blue", xs, nominal, radius),
    ]


def test_links_match_forward_kinematics(tmp_path):
    panels = _panels()
    anim = animation.arm_animation(panels, panels[0].xs[:, :2], frames=5, dpi=40)
    try:
        np.testing.assert_array_equal(anim.samples, [0, 3, 6, 9, 12])
        lengths = np.asarray(arm.model.PAPER_LENGTHS)
        for i, k in enumerate(anim.samples):
            anim.update(i)
            theta = panels[0].xs[k, 2:]
            for links in anim.links:
                x, y = (np.asarray(v) for v in links.get_data())
                # Independent: each joint is the previous one plus l_i (cos, sin)(th_i).
                np.testing.assert_allclose(x[0], 0.0)
                np.testing.assert_allclose(np.diff(x), lengths * np.cos(theta), atol=1e-12)
                np.testing.assert_allclose(np.diff(y), lengths * np.sin(theta), atol=1e-12)
                tip = arm.forward_kinematics(theta, arm.paper_params(np.float64))
                np.testing.assert_allclose([x[-1], y[-1]], tip, atol=1e-12)
            ideal_tube, smooth_tube = anim.tubes
            assert not ideal_tube.get_visible()
            j = min(k, 11)
            nominal_tip = arm.forward_kinematics(
                panels[1].nominal[j, 2:], arm.paper_params(np.float64)
            )
            np.testing.assert_allclose(smooth_tube.get_center(), nominal_tip, atol=1e-12)
            # The disc radius is ||l||_2 times the angle-tube radius (sqrt(20) for the paper).
            np.testing.assert_allclose(
                smooth_tube.get_radius(), np.sqrt(20.0) * panels[1].tube_radius[j], rtol=1e-12
            )
    finally:
        animation.write_gif(anim, tmp_path / "links.gif")  # renders, then closes the figure


def test_lipschitz_constant_bounds_the_kinematics():
    # sup ||J(th)||_2 over random angles stays below ||l||_2 and reaches it with aligned links.
    lengths = np.asarray(arm.model.PAPER_LENGTHS)
    rng = np.random.default_rng(0)
    lip = animation.kinematics_lipschitz(lengths)
    for th in rng.uniform(-np.pi, np.pi, size=(200, 3)):
        J = np.stack([-lengths * np.sin(th), lengths * np.cos(th)])
        assert np.linalg.norm(J, 2) <= lip * (1 + 1e-12)
    J = np.stack([-lengths * np.sin(np.full(3, 0.3)), lengths * np.cos(np.full(3, 0.3))])
    np.testing.assert_allclose(np.linalg.norm(J, 2), lip, rtol=1e-12)


def test_gif_frames_and_size(tmp_path):
    Image = pytest.importorskip("PIL.Image")
    panels = _panels()
    anim = animation.arm_animation(panels, panels[0].xs[:, :2], frames=4, figsize=(4, 2), dpi=50)
    path = animation.write_gif(anim, tmp_path / "arm.gif", fps=5)
    with Image.open(path) as im:
        assert im.n_frames == 4
        assert im.size == (200, 100)
    assert (tmp_path / "arm.gif").stat().st_size < 2_000_000


def test_bad_frames_are_named():
    with pytest.raises(ValueError, match="frames"):
        animation.frame_samples(10, 1)
    with pytest.raises(ValueError, match="panels"):
        animation.arm_animation([], np.zeros((2, 2)))
