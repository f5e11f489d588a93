"""Figures of demonstrations, rollouts, vector fields and mixtures (2-D).

matplotlib is imported inside the functions only, so ``import seds_opt`` (and even
``import seds_opt.plotting``) does not load it. Every plotting function takes an optional
``ax``; when it is ``None`` a new figure and axes are created with ``pyplot.subplots``.
Every function returns the artists it drew, so callers can restyle or remove them.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from ._io import save_figure as _save_figure_atomic
from ._validation import as_1d_float, as_2d_float, check_int, check_positive
from .exceptions import DimensionError, InvalidTypeError, InvalidValueError
from .gmm import GMM

__all__ = [
    "plot_demonstrations",
    "plot_trajectories",
    "plot_streamlines",
    "plot_gmm_ellipses",
    "plot_lasa_result",
    "save_figure",
    "figure_bytes",
]


def _get_ax(ax):
    """Return ``ax``, or the axes of a new figure when it is ``None``."""
    if ax is None:
        import matplotlib.pyplot as plt

        _, ax = plt.subplots(figsize=(5.0, 5.0))
    return ax


def _curves(curves, name: str) -> list[np.ndarray]:
    """Validate a sequence of (T_i, 2) arrays; a single (T, 2) array counts as one curve."""
    if isinstance(curves, np.ndarray) and curves.ndim == 2:
        curves = [curves]
    try:
        items = list(curves)
    except TypeError:
        raise InvalidTypeError(
            f"{name} must be a sequence of (T_i, 2) arrays, got {type(curves).__name__}"
        ) from None
    return [as_2d_float(c, f"{name}[{i}]", n_cols=2) for i, c in enumerate(items)]


def _plot_curves(curves: list[np.ndarray], ax, defaults: dict, style: dict) -> list:
    kwargs = {**defaults, **style}
    lines = []
    for c in curves:
        lines.extend(ax.plot(c[:, 0], c[:, 1], **kwargs))
        kwargs.pop("label", None)  # one legend entry per call
    return lines


def plot_demonstrations(demos, ax=None, **style) -> list:
    """Plot demonstrated 2-D paths as solid lines.

    Parameters
    ----------
    demos : sequence of array-like of shape (T_i, 2)
        One array per demonstration (a single (T, 2) array is one demonstration; a
        (n_demos, T, 2) array is also accepted).
    ax : matplotlib.axes.Axes, optional
        Axes to draw on; a new figure is created when ``None``.
    **style
        Passed to ``Axes.plot`` (defaults: red, line width 1.5). A ``label`` is given to
        the first line only.

    Returns
    -------
    lines : list of matplotlib.lines.Line2D
        One per demonstration.

    Raises
    ------
    DimensionError
        If a demonstration is not of shape (T_i, 2).
    ValueError
        If a demonstration holds non-finite values.
    """
    curves = _curves(demos, "demos")
    ax = _get_ax(ax)
    return _plot_curves(curves, ax, {"color": "tab:red", "linewidth": 1.5}, style)


def plot_trajectories(trajectories, ax=None, **style) -> list:
    """Plot reproduced 2-D trajectories (rollouts) as dashed lines.

    Parameters
    ----------
    trajectories : sequence of array-like of shape (T_i, 2)
        One array per trajectory (a single (T, 2) array, or a (n, T, 2) array such as
        ``RolloutResult.trajectories``, is also accepted).
    ax : matplotlib.axes.Axes, optional
        Axes to draw on; a new figure is created when ``None``.
    **style
        Passed to ``Axes.plot`` (defaults: black, dashed, line width 1.2). A ``label`` is
        given to the first line only.

    Returns
    -------
    lines : list of matplotlib.lines.Line2D
        One per trajectory.

    Raises
    ------
    DimensionError
        If a trajectory is not of shape (T_i, 2).
    ValueError
        If a trajectory holds non-finite values.
    """
    curves = _curves(trajectories, "trajectories")
    ax = _get_ax(ax)
    return _plot_curves(curves, ax, {"color": "black", "linestyle": "--", "linewidth": 1.2}, style)


def _bounds(bounds) -> tuple[float, float, float, float]:
    b = as_1d_float(bounds, "bounds", length=4)
    xmin, xmax, ymin, ymax = (float(v) for v in b)
    if not (xmin < xmax and ymin < ymax):
        raise InvalidValueError(
            f"bounds must be (xmin, xmax, ymin, ymax) with xmin < xmax and ymin < ymax, got {bounds}"
        )
    return xmin, xmax, ymin, ymax


def _plot_attractor(ax, attractor) -> list:
    point = as_1d_float(attractor, "attractor", length=2)
    return ax.plot(
        [point[0]], [point[1]], linestyle="none", marker="*", markersize=14,
        markerfacecolor="black", markeredgecolor="white", zorder=5,
    )


def plot_streamlines(
    f: Callable[[np.ndarray], np.ndarray],
    bounds,
    ax=None,
    resolution: int = 200,
    attractor=None,
    density: float = 1.5,
    **style,
) -> list:
    """Streamlines of a planar vector field ``x_dot = f(x)`` over a rectangle.

    The field is evaluated once, in a single batched call, on a
    ``resolution x resolution`` grid. Grid points where ``f`` returns a non-finite value
    are masked (no streamline passes through them).

    Parameters
    ----------
    f : callable
        Maps states of shape (n, 2) to velocities of shape (n, 2), e.g.
        :meth:`seds_opt.DSModel.predict`.
    bounds : sequence of 4 floats
        ``(xmin, xmax, ymin, ymax)`` of the plotted region.
    ax : matplotlib.axes.Axes, optional
        Axes to draw on; a new figure is created when ``None``.
    resolution : int
        Grid points per axis, at least 2.
    attractor : array-like of shape (2,), optional
        Marked with a star when given.
    density : float
        Streamline density, passed to ``Axes.streamplot``.
    **style
        Passed to ``Axes.streamplot`` (defaults: light grey, line width 0.7, arrow size 0.8).

    Returns
    -------
    artists : list
        The ``StreamplotSet`` returned by ``Axes.streamplot``, followed by the attractor
        marker (a ``Line2D``) when ``attractor`` is given.

    Raises
    ------
    DimensionError
        If ``bounds`` does not have 4 entries, ``attractor`` is not of length 2, or ``f``
        does not return an array of shape (n, 2).
    ValueError
        If the bounds are not ordered or not finite.
    """
    xmin, xmax, ymin, ymax = _bounds(bounds)
    resolution = check_int(resolution, "resolution", minimum=2)
    density = check_positive(density, "density")
    xs = np.linspace(xmin, xmax, resolution)
    ys = np.linspace(ymin, ymax, resolution)
    gx, gy = np.meshgrid(xs, ys)
    states = np.column_stack([gx.ravel(), gy.ravel()])
    vel = np.asarray(f(states), dtype=float)
    if vel.shape != states.shape:
        raise DimensionError(f"f must map an (n, 2) array to an (n, 2) array, got output shape {vel.shape}")
    u = np.ma.masked_invalid(vel[:, 0].reshape(gx.shape))
    v = np.ma.masked_invalid(vel[:, 1].reshape(gx.shape))
    ax = _get_ax(ax)
    kwargs = {"color": "0.75", "linewidth": 0.7, "arrowsize": 0.8, "density": density, "zorder": 0, **style}
    artists = [ax.streamplot(xs, ys, u, v, **kwargs)]
    if attractor is not None:
        artists.extend(_plot_attractor(ax, attractor))
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    return artists


def plot_gmm_ellipses(gmm, dims=(0, 1), ax=None, n_std: float = 1.0, **style) -> list:
    """Ellipses of the Gaussian components, marginalised onto two dimensions.

    Each ellipse is the ``n_std``-standard-deviation contour of component ``k``'s marginal
    on ``dims``. Its opacity grows with the prior: ``alpha_k = alpha * (0.25 + 0.75 *
    pi_k / max_j pi_j)``, so the heaviest component has opacity ``alpha``.

    Parameters
    ----------
    gmm : GMM or DSModel
        The mixture (a model's joint GMM over ``[xi, xi_dot]`` is taken from its ``.gmm``).
    dims : pair of int
        The two (distinct) dimensions to plot; ``(0, 1)`` are the positions of a 2-D model.
    ax : matplotlib.axes.Axes, optional
        Axes to draw on; a new figure is created when ``None``.
    n_std : float
        Size of the ellipse in standard deviations along each principal axis, > 0.
    **style
        Passed to ``matplotlib.patches.Ellipse`` (defaults: face colour ``tab:blue``,
        edge colour ``navy``, ``alpha=0.5``).

    Returns
    -------
    ellipses : list of matplotlib.patches.Ellipse
        One per component.

    Raises
    ------
    TypeError
        If ``gmm`` is neither a GMM nor has a ``.gmm`` GMM attribute.
    DimensionError
        If ``dims`` is not two distinct valid dimension indices.
    """
    from matplotlib.patches import Ellipse

    if not isinstance(gmm, GMM):
        inner = getattr(gmm, "gmm", None)
        if not isinstance(inner, GMM):
            raise InvalidTypeError(f"gmm must be a seds_opt.GMM or a DSModel, got {type(gmm).__name__}")
        gmm = inner
    dims_arr = np.asarray(dims)
    if (
        dims_arr.shape != (2,)
        or not np.issubdtype(dims_arr.dtype, np.integer)
        or dims_arr[0] == dims_arr[1]
        or np.any(dims_arr < 0)
        or np.any(dims_arr >= gmm.n_features)
    ):
        raise DimensionError(
            f"dims must be two distinct integers in [0, {gmm.n_features - 1}], got {dims!r}"
        )
    n_std = check_positive(n_std, "n_std")
    ax = _get_ax(ax)
    style = {"facecolor": "tab:blue", "edgecolor": "navy", "linewidth": 1.0, "zorder": 1, **style}
    alpha_max = float(style.pop("alpha", 0.5))
    weights = gmm.priors / gmm.priors.max()
    idx = dims_arr.astype(int)
    ellipses = []
    for k in range(gmm.n_components):
        cov = gmm.covariances[k][np.ix_(idx, idx)]
        evals, evecs = np.linalg.eigh(cov)  # ascending; the last eigenvector is the major axis
        major = evecs[:, 1]
        angle = float(np.degrees(np.arctan2(major[1], major[0])))
        width, height = 2.0 * n_std * np.sqrt(np.maximum(evals[::-1], 0.0))
        patch = Ellipse(
            xy=tuple(gmm.means[k, idx]), width=float(width), height=float(height), angle=angle,
            alpha=alpha_max * (0.25 + 0.75 * float(weights[k])), **style,
        )
        ax.add_patch(patch)
        ellipses.append(patch)
    ax.autoscale_view()
    return ellipses


def _data_bounds(curves: list[np.ndarray], margin: float = 0.1) -> tuple[float, float, float, float]:
    pts = np.vstack(curves)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    span = np.maximum(hi - lo, 1e-9)
    lo, hi = lo - margin * span, hi + margin * span
    return float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])


def plot_lasa_result(
    demos_train,
    demos_test,
    reproductions,
    f,
    gmm,
    title: str,
    ax=None,
    *,
    attractor=None,
    resolution: int = 150,
    unit: str = "mm",
) -> dict[str, list]:
    """One-panel summary of a model fitted on a LASA shape.

    Draws, from back to front: the streamlines of ``f`` (light grey) over the data's
    bounding box plus a 10 % margin, the GMM position ellipses, the training
    demonstrations (red), the test demonstrations (blue), the reproductions (black,
    dashed) and the attractor (star), with a legend and ``title``.

    Parameters
    ----------
    demos_train, demos_test : sequence of array-like of shape (T_i, 2)
        Demonstrated positions; either may be empty (but not both together with
        ``reproductions``).
    reproductions : sequence of array-like of shape (T_i, 2)
        Rolled-out trajectories; may be empty.
    f : callable or None
        Maps (n, 2) states to (n, 2) velocities (e.g. a :class:`~seds_opt.DSModel`);
        no streamlines when ``None``.
    gmm : GMM, DSModel or None
        Mixture whose dimensions (0, 1) are drawn as ellipses; none when ``None``.
    title : str
        Axes title.
    ax : matplotlib.axes.Axes, optional
        Axes to draw on; a new figure is created when ``None``.
    attractor : array-like of shape (2,), optional
        Defaults to ``f.attractor`` when ``f`` has one, else the mean end point of the
        training demonstrations (or of the test ones if there are none).
    resolution : int
        Streamline grid resolution per axis.
    unit : str
        Unit of the positions, in the axis labels (LASA's are millimetres).

    Returns
    -------
    artists : dict of str to list
        Keys ``"streamlines"``, ``"ellipses"``, ``"train"``, ``"test"``,
        ``"reproductions"``, ``"attractor"`` and ``"legend"``; each maps to the list of
        artists drawn for it (empty when that part was skipped).

    Raises
    ------
    DimensionError
        If an array is not of shape (T_i, 2), or there are no curves at all.
    ValueError
        If an array holds non-finite values.
    """
    train = _curves(demos_train, "demos_train")
    test = _curves(demos_test, "demos_test")
    repro = _curves(reproductions, "reproductions")
    demos = train or test
    if not (demos or repro):
        raise DimensionError("plot_lasa_result needs at least one demonstration or reproduction, got none")
    if attractor is None:
        attractor = getattr(f, "attractor", None)
    if attractor is None:
        attractor = np.mean([d[-1] for d in (demos or repro)], axis=0)
    attractor = as_1d_float(attractor, "attractor", length=2)
    ax = _get_ax(ax)
    out: dict[str, list] = {k: [] for k in ("streamlines", "ellipses", "train", "test", "reproductions")}
    bounds = _data_bounds(train + test + repro + [attractor[None, :]])
    if f is not None:
        out["streamlines"] = plot_streamlines(f, bounds, ax=ax, resolution=resolution)
    if gmm is not None:
        out["ellipses"] = plot_gmm_ellipses(gmm, dims=(0, 1), ax=ax)
    if train:
        out["train"] = plot_demonstrations(train, ax=ax, color="tab:red", label="train demos", zorder=2)
    if test:
        out["test"] = plot_demonstrations(test, ax=ax, color="tab:blue", label="test demos", zorder=2)
    if repro:
        out["reproductions"] = plot_trajectories(repro, ax=ax, label="reproductions", zorder=3)
    out["attractor"] = _plot_attractor(ax, attractor)
    ax.set_xlim(bounds[0], bounds[1])
    ax.set_ylim(bounds[2], bounds[3])
    ax.set_aspect("equal", adjustable="box")
    ax.set_title(str(title))
    ax.set_xlabel(f"$x_1$ [{unit}]")
    ax.set_ylabel(f"$x_2$ [{unit}]")
    out["legend"] = [ax.legend(loc="best", fontsize="small")] if (train or test or repro) else []
    return out


def save_figure(fig, path, dpi: int = 120) -> Path:
    """Save a figure (creating parent folders) and close it.

    Parameters
    ----------
    fig : matplotlib.figure.Figure or matplotlib.axes.Axes
        The figure to save (an axes stands for its figure).
    path : str or os.PathLike
        Output file; the format follows the suffix (``.png``, ``.pdf``, ``.svg``, ...).
    dpi : int
        Resolution of raster output.

    Returns
    -------
    path : pathlib.Path
        The written file.

    Raises
    ------
    TypeError
        If ``fig`` is neither a Figure nor an Axes.
    """
    import matplotlib.pyplot as plt
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure, SubFigure

    if isinstance(fig, Axes):
        fig = fig.figure
    if isinstance(fig, SubFigure):
        fig = fig.figure  # the root figure holding the subfigure
    if not isinstance(fig, Figure):
        raise InvalidTypeError(f"fig must be a matplotlib Figure or Axes, got {type(fig).__name__}")
    dpi = check_int(dpi, "dpi")
    path = Path(path)
    try:
        _save_figure_atomic(fig, path, dpi=dpi, bbox_inches="tight")
    finally:
        plt.close(fig)
    return path



def figure_bytes(fig, fmt: str = "png", dpi: int = 120) -> bytes:
    """The file :func:`save_figure` would write, as bytes, and close the figure.

    For figures drawn in a worker process: the bytes travel back and the main process writes them
    (inside its staged outputs), so what lands on disk is the same as from a serial run.

    Parameters
    ----------
    fig : matplotlib.figure.Figure or matplotlib.axes.Axes
    fmt : str
        Format, as for ``savefig`` (``"png"``, ``"pdf"``, ``"svg"``).
    dpi : int
        Resolution of raster output.
    """
    import io

    import matplotlib.pyplot as plt
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure, SubFigure

    if isinstance(fig, Axes):
        fig = fig.figure
    if isinstance(fig, SubFigure):
        fig = fig.figure
    if not isinstance(fig, Figure):
        raise InvalidTypeError(f"fig must be a matplotlib Figure or Axes, got {type(fig).__name__}")
    dpi = check_int(dpi, "dpi")
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format=fmt, dpi=dpi, bbox_inches="tight")
    finally:
        plt.close(fig)
    return buf.getvalue()
