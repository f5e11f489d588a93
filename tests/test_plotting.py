"""Tests of seds_opt.plotting on the Agg backend."""

from __future__ import annotations

import subprocess
import sys

import matplotlib
import matplotlib.image
import numpy as np
import pytest

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Ellipse  # noqa: E402
from matplotlib.streamplot import StreamplotSet  # noqa: E402

from seds_opt import GMM, DSModel  # noqa: E402
from seds_opt.exceptions import DimensionError  # noqa: E402
from seds_opt.plotting import (  # noqa: E402
    plot_demonstrations,
    plot_gmm_ellipses,
    plot_lasa_result,
    plot_streamlines,
    plot_trajectories,
    save_figure,
)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def _demos(n: int = 3, T: int = 50, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    t = np.linspace(1.0, 0.0, T)[:, None]
    return [np.hstack([t * (20 + rng.normal()), np.sin(3 * t) * (10 + rng.normal())]) for _ in range(n)]


def _model() -> DSModel:
    # two components over [x, y, xdot, ydot] whose local models are xdot = -x
    means = np.array([[10.0, 5.0, -10.0, -5.0], [-5.0, 2.0, 5.0, -2.0]])
    covs = np.empty((2, 4, 4))
    for k, s in enumerate((np.diag([16.0, 4.0]), np.diag([4.0, 9.0]))):
        covs[k] = np.block([[s, -s], [-s, s + 0.5 * np.eye(2)]])
    return DSModel(GMM([0.3, 0.7], means, covs), [0.0, 0.0])


def test_plot_demonstrations_returns_lines_and_creates_axes():
    demos = _demos()
    lines = plot_demonstrations(demos, label="demos")
    assert len(lines) == 3 and all(isinstance(line, Line2D) for line in lines)
    np.testing.assert_array_equal(lines[1].get_xdata(), demos[1][:, 0])
    assert lines[0].get_label() == "demos" and lines[1].get_label().startswith("_")
    assert lines[0].axes is not None


def test_plot_demonstrations_on_given_axes_and_single_array():
    fig, ax = plt.subplots()
    lines = plot_demonstrations(_demos(1)[0], ax=ax, color="green")
    assert len(lines) == 1 and lines[0].axes is ax
    assert lines[0].get_color() == "green"


def test_plot_demonstrations_bad_shape():
    with pytest.raises(DimensionError, match=r"demos\[1\] must have 2 columns"):
        plot_demonstrations([np.zeros((5, 2)), np.zeros((5, 3))])


def test_plot_trajectories_dashed_and_3d_stack():
    fig, ax = plt.subplots()
    stack = np.stack(_demos(4))  # (n, T, 2), like RolloutResult.trajectories
    lines = plot_trajectories(stack, ax=ax)
    assert len(lines) == 4 and all(line.get_linestyle() == "--" for line in lines)
    for line, traj in zip(lines, stack, strict=True):
        np.testing.assert_array_equal(line.get_xydata(), traj)


def test_plot_streamlines_returns_streamplot_and_attractor():
    fig, ax = plt.subplots()
    artists = plot_streamlines(lambda X: -X, (-10, 10, -5, 5), ax=ax, resolution=30, attractor=[0, 0])
    assert isinstance(artists[0], StreamplotSet)
    assert isinstance(artists[1], Line2D) and artists[1].get_marker() == "*"
    assert ax.get_xlim() == (-10.0, 10.0) and ax.get_ylim() == (-5.0, 5.0)


def test_plot_streamlines_masks_non_finite():
    def f(X):
        V = -X
        V[X[:, 0] > 0] = np.nan
        return V

    artists = plot_streamlines(f, (-1, 1, -1, 1), resolution=20)
    assert len(artists) == 1 and isinstance(artists[0], StreamplotSet)


def test_plot_streamlines_bad_arguments():
    with pytest.raises(ValueError, match="xmin < xmax"):
        plot_streamlines(lambda X: -X, (1, -1, -1, 1))
    with pytest.raises(DimensionError, match="bounds must have length 4"):
        plot_streamlines(lambda X: -X, (1, -1, -1))
    with pytest.raises(DimensionError, match="f must map an"):
        plot_streamlines(lambda X: X[:, :1], (-1, 1, -1, 1), resolution=5)
    with pytest.raises(ValueError, match="resolution must be >= 2"):
        plot_streamlines(lambda X: -X, (-1, 1, -1, 1), resolution=1)


def test_plot_gmm_ellipses_geometry_and_alpha():
    model = _model()
    fig, ax = plt.subplots()
    ellipses = plot_gmm_ellipses(model.gmm, ax=ax, n_std=2.0)
    assert len(ellipses) == 2 and all(isinstance(e, Ellipse) for e in ellipses)
    e0, e1 = ellipses
    # component 0: variances (16, 4) -> major axis along x, width 2*2*4, height 2*2*2
    assert e0.center == pytest.approx((10.0, 5.0))
    assert (e0.width, e0.height) == pytest.approx((16.0, 8.0))
    assert np.cos(np.radians(e0.angle)) ** 2 == pytest.approx(1.0)
    # component 1: variances (4, 9) -> major axis along y
    assert (e1.width, e1.height) == pytest.approx((12.0, 8.0))
    assert np.sin(np.radians(e1.angle)) ** 2 == pytest.approx(1.0)
    # alpha follows the prior; the heaviest component gets the full alpha
    assert e1.get_alpha() == pytest.approx(0.5)
    assert e0.get_alpha() < e1.get_alpha()


def test_plot_gmm_ellipses_accepts_model_and_other_dims():
    ellipses = plot_gmm_ellipses(_model(), dims=(2, 3), facecolor="none")
    assert len(ellipses) == 2
    assert ellipses[0].center == pytest.approx((-10.0, -5.0))


def test_plot_gmm_ellipses_bad_arguments():
    with pytest.raises(DimensionError, match="dims must be two distinct integers"):
        plot_gmm_ellipses(_model().gmm, dims=(0, 0))
    with pytest.raises(DimensionError, match="dims must be two distinct integers"):
        plot_gmm_ellipses(_model().gmm, dims=(0, 4))
    with pytest.raises(TypeError, match="gmm must be a seds_opt.GMM"):
        plot_gmm_ellipses(np.eye(2))


def test_plot_lasa_result_and_save(tmp_path):
    model = _model()
    demos = _demos(5)
    out = plot_lasa_result(demos[:3], demos[3:], _demos(2, seed=9), model, model.gmm, "Test shape")
    ax = out["train"][0].axes
    assert ax.get_xlabel() == "$x_1$ [mm]" and ax.get_ylabel() == "$x_2$ [mm]"
    assert set(out) == {"streamlines", "ellipses", "train", "test", "reproductions", "attractor", "legend"}
    assert isinstance(out["streamlines"][0], StreamplotSet)
    assert len(out["ellipses"]) == 2 and len(out["train"]) == 3 and len(out["test"]) == 2
    assert all(line.get_linestyle() == "--" for line in out["reproductions"])
    assert out["train"][0].get_color() != out["test"][0].get_color()
    assert out["attractor"][0].get_marker() == "*"
    ax = out["train"][0].axes
    assert ax.get_title() == "Test shape"
    fig = ax.figure
    path = save_figure(fig, tmp_path / "nested" / "dir" / "result.png", dpi=60)
    assert path.read_bytes()[:8] == PNG_MAGIC
    assert not plt.fignum_exists(fig.number)


def test_plot_lasa_result_optional_parts():
    fig, ax = plt.subplots()
    out = plot_lasa_result(_demos(2), [], [], None, None, "only demos", ax=ax)
    assert out["streamlines"] == [] and out["ellipses"] == [] and out["reproductions"] == []
    assert len(out["train"]) == 2 and len(out["attractor"]) == 1
    with pytest.raises(DimensionError, match="at least one demonstration"):
        plot_lasa_result([], [], [], None, None, "nothing", ax=ax)


def test_save_figure_accepts_axes(tmp_path):
    fig, ax = plt.subplots(figsize=(3.0, 2.0))
    plot_demonstrations(_demos(1), ax=ax)
    path = save_figure(ax, tmp_path / "a.png", dpi=50)
    assert path.read_bytes()[:8] == PNG_MAGIC
    # the axes' own figure was written (at most its 150 x 100 pixels: the bounding box is tight), and closed
    img = matplotlib.image.imread(path)
    assert img.shape[0] <= 100 and img.shape[1] <= 150 and len(np.unique(img.reshape(-1, img.shape[-1]), axis=0)) > 2
    assert not plt.fignum_exists(fig.number)
    with pytest.raises(TypeError, match="fig must be a matplotlib Figure"):
        save_figure("not a figure", tmp_path / "b.png")


def test_core_import_does_not_load_matplotlib():
    code = (
        "import sys\n"
        "import seds_opt, seds_opt.plotting, seds_opt.analysis.metrics\n"
        "assert 'matplotlib' not in sys.modules, sorted(m for m in sys.modules if 'matplotlib' in m)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr


# ------------------------------------------------------------------ the Katana experiment panels
def _episode(n: int = 50):
    pytest.importorskip("pybullet")  # the experiments module loads the simulated world
    from seds_opt.sim.experiments import Episode

    t = np.arange(n) / 90.0
    ball = np.column_stack([0.4 - 0.1 * t, 0.05 * t, np.full(n, 0.02)])
    tcp = ball + np.exp(-3 * t)[:, None] * np.array([0.05, -0.02, 0.03])
    z3, z5 = np.zeros((n, 3)), np.zeros((n, 5))
    ms = np.ones(n)
    return Episode(controller="learned", t=t, tcp=tcp, tcp_velocity=np.gradient(tcp, t, axis=0), ball=ball,
                   ball_velocity=np.gradient(ball, t, axis=0), estimate=ball, estimate_velocity=z3 + [-0.1, 0.05, 0],
                   detection=ball, occlusion=np.zeros(n), reference=np.hstack([ball - tcp, z3]), q=z5,
                   qd_command=z5, render_ms=ms, sensor_ms=ms, detect_ms=ms, control_ms=ms, physics_ms=ms,
                   wall_time=0.5, cpu_time=0.5, speed_limits=np.ones(5), accel_limits=np.ones(5))


def test_katana_panels_draw_the_episode_with_labelled_axes(tmp_path):
    from seds_opt.sim import figures
    from seds_opt.sim.experiments import ExperimentConfig

    ep, cfg = _episode(), ExperimentConfig()
    pos = figures.plot_positions(ep)
    np.testing.assert_array_equal(pos[0].get_ydata(), ep.ball[:, 0])  # ball x, then TCP x, per axis
    np.testing.assert_array_equal(pos[3].get_ydata(), ep.tcp[:, 1])
    assert (pos[0].axes.get_xlabel(), pos[0].axes.get_ylabel()) == ("t [s]", "position [m]")
    side = figures.plot_paths(ep, ep, dims=(0, 2))
    np.testing.assert_array_equal(side[1].get_xydata(), ep.tcp[:, [0, 2]])
    assert side[2].get_label() == "TCP, baseline"
    assert (side[0].axes.get_xlabel(), side[0].axes.get_ylabel(), side[0].axes.get_title()) == (
        "x [m]", "z [m]", "paths, side view (x-z)")
    err = figures.plot_errors(ep, None, cfg)
    np.testing.assert_allclose(err[0].get_ydata(), ep.position_error)
    # the thresholds drawn are the config's
    assert [a.get_ydata()[0] for a in err[2:4]] == [cfg.position_threshold, cfg.velocity_threshold]
    assert err[0].axes.get_yscale() == "log"
    ref = figures.plot_reference(ep)
    assert [line.get_label() for line in ref[:6]] == ["x_r", "y_r", "z_r", "ẋ_r", "ẏ_r", "ż_r"]
    path = figures.plot_experiment("2", ep, ep, cfg, tmp_path / "k.png")
    assert path.read_bytes()[:8] == PNG_MAGIC
