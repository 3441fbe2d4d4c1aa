"""Figures of a run computed from its bag alone (the paper's Figs. 4 and 6-9, and a run's merged
slip map when its robots kept one, issue 28), for ``swarm report BAG_DIR --plots OUT_DIR``.

:func:`write_figures` writes one PNG per figure whose topics the bag has (a figure whose inputs
are missing is skipped silently) and a ``summary.md`` with the metrics of
:func:`bringup_scripts.report.metrics.compute` and a link to every PNG. Each robot keeps one colour in
every figure; the reference robot R_r is dashed grey.
"""
from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import matplotlib

matplotlib.use("Agg")  # files only, never a window

import matplotlib.pyplot as plt  # noqa: E402 - after the backend is chosen
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.colors import ListedColormap, Normalize  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from bringup_scripts.bags.reader import bag_topics, read_messages  # noqa: E402
from bringup_scripts.bringup import slip_maps  # noqa: E402
from bringup_scripts.report import metrics as report  # noqa: E402
from formation_core import metrics  # noqa: E402
from swarm_ros import topics  # noqa: E402

__all__ = ["FIGURES", "SUMMARY", "Run", "load_run", "robot_colours", "write_figures"]

DPI = 120
SUMMARY = "summary.md"
LEADER_COLOUR = "black"
REFERENCE_STYLE: dict[str, Any] = {"color": "0.45", "linestyle": "--", "linewidth": 1.6,
                                   "label": "reference $R_r$"}
SNAPSHOTS = 4  # formation slots are drawn at this many instants
SLIP_MAP_COLORMAP = "viridis"  # sequential: a slip mu is a magnitude, not a signed deviation
SLIP_MAP_MARGIN_CELLS = 2  # the map's axes: its known cells and this many cells around them


def _listed_colours(name: str) -> tuple[Any, ...]:
    """The colours of the listed colormap ``name`` (a tuple of RGB tuples; the stubs say only
    Colormap and ArrayLike)."""
    cmap = cast(ListedColormap, matplotlib.colormaps[name])
    return cast(tuple[Any, ...], cmap.colors)


# tab10 without its grey (grey is the reference's), then tab20 for very large swarms
_PALETTE = [c for i, c in enumerate(_listed_colours("tab10")) if i != 7]
_PALETTE += list(_listed_colours("tab20")[1::2])


@dataclass
class Run:
    """What the figures need from one bag: per-topic series, roles, colours, commands."""

    bag_dir: Path
    series: dict[str, np.ndarray]
    robots: list[str]
    leader: str | None
    followers: list[str]
    colours: dict[str, Any]
    commands: dict[str, np.ndarray] = field(default_factory=dict)  # robot -> rows (t, v, omega)

    def get(self, robot: str | None, name: str) -> np.ndarray | None:
        """Series of ``/<robot>/<name>``, or None when the bag lacks it."""
        return None if robot is None else self.series.get(topics.qualified(robot, name))

    def having(self, name: str, robots: Iterable[str] | None = None) -> list[str]:
        """The robots (of ``robots``, default all) whose bag has ``/<robot>/<name>``."""
        return [r for r in (self.robots if robots is None else robots) if self.get(r, name) is not None]


# ------------------------------------------------------------------------------------ loading
def robot_colours(robots: Sequence[str], leader: str | None) -> dict[str, Any]:
    """One colour per robot: the leader black, the others in name order from a fixed palette."""
    others = [r for r in robots if r != leader]
    colours: dict[str, Any] = {r: _PALETTE[i % len(_PALETTE)] for i, r in enumerate(others)}
    if leader is not None:
        colours[leader] = LEADER_COLOUR
    return colours


def load_commands(bag_dir: Path, robots: Iterable[str]) -> dict[str, np.ndarray]:
    """Per robot, rows (t, v, omega) of its ``cmd_vel`` (Twist or TwistStamped), timed by each
    message's log time (simulated time: plain Twist has no stamp)."""
    wanted = {topics.qualified(r, topics.CMD_VEL): r for r in robots}
    rows: dict[str, list[tuple[float, float, float]]] = {}
    for m in read_messages(bag_dir, wanted):
        twist = getattr(m.message, "twist", m.message)
        rows.setdefault(wanted[m.topic], []).append(
            (m.log_time_ns * 1e-9, twist.linear.x, twist.angular.z))
    return {robot: np.array(values) for robot, values in rows.items()}


def load_run(bag_dir: Path | str) -> Run:
    """Series, leader, followers and commands of a bag (roles as :mod:`report` reads them)."""
    bag_dir = Path(bag_dir)
    series = report.load_series(bag_dir)
    robots = report.robots_in(series)
    with_reference = [r for r in robots if topics.qualified(r, topics.REFERENCE) in series]
    leader = with_reference[0] if with_reference else report._leader_without_reference(series, robots)
    robots.sort(key=lambda r: r != leader)  # the leader first (stable: the rest stay in name order)
    followers = [r for r in robots if topics.qualified(r, topics.LEADER_ESTIMATE) in series]
    return Run(bag_dir, series, robots, leader, followers, robot_colours(robots, leader),
               load_commands(bag_dir, robots))


def _known(run: Run, robot: str | None, name: str) -> np.ndarray:
    """Series of ``/<robot>/<name>`` where the bag is known to have it (every robot's odometry,
    the topic a robot was selected by with :meth:`Run.having`)."""
    rows = run.get(robot, name)
    assert rows is not None
    return rows


# --------------------------------------------------------------------------------- derived data
def _inside(t: np.ndarray, span: np.ndarray) -> np.ndarray:
    """``t`` restricted to the time range of the rows ``span``."""
    return t[(t >= span[0, 0]) & (t <= span[-1, 0])]


def reference_error(run: Run) -> tuple[np.ndarray, np.ndarray] | None:
    """(t, |p_0 - p_r|) at the leader's odometry stamps, as report.compute measures it."""
    odom, ref = run.get(run.leader, topics.ODOM), run.get(run.leader, topics.REFERENCE)
    if odom is None or ref is None:
        return None
    t = _inside(odom[:, 0], ref)
    own = metrics.resample(t, odom[:, 0], odom[:, 1:3])
    return t, metrics.position_error(own, metrics.resample(t, ref[:, 0], ref[:, 1:3]))


def observer_errors(run: Run, follower: str) -> tuple[np.ndarray, np.ndarray] | None:
    """(t, rows |p_hat - p_0|, |v_hat - v_0|, |omega_hat - omega_0|) at the estimate stamps, the
    leader's odometry interpolated there."""
    est, lodom = run.get(follower, topics.LEADER_ESTIMATE), run.get(run.leader, topics.ODOM)
    if est is None or lodom is None:
        return None
    est = est[(est[:, 0] >= lodom[0, 0]) & (est[:, 0] <= lodom[-1, 0])]
    truth = metrics.resample(est[:, 0], lodom[:, 0], lodom[:, 1:6], angle_columns=(2,))
    e = est[:, 1:6] - truth
    return est[:, 0], np.column_stack([np.hypot(e[:, 0], e[:, 1]), np.abs(e[:, 3]), np.abs(e[:, 4])])


@dataclass
class FormationErrors:
    """SPEC 6 errors on each follower's odometry stamps: ``per_follower[f] = (t, |e_f|)`` and the
    total ``E(t)`` against R_r (None without a reference)."""

    per_follower: dict[str, tuple[np.ndarray, np.ndarray]]
    total: tuple[np.ndarray, np.ndarray] | None


def formation_errors(run: Run) -> FormationErrors | None:
    """e_i(t) = p_0 + Delta_i(t) - p_i and E(t) = sum_i |(p_i, theta_i) - (p_r + Delta_i, theta_r)|,
    computed exactly as ``report._formation_metrics`` does (offsets held before their first sample)."""
    lodom, ref = run.get(run.leader, topics.ODOM), run.get(run.leader, topics.REFERENCE)
    if lodom is None:
        return None
    per: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    terms: list[tuple[np.ndarray, np.ndarray]] = []
    for f in run.having(topics.FORMATION_OFFSET, run.followers):
        odom, offsets = _known(run, f, topics.ODOM), _known(run, f, topics.FORMATION_OFFSET)
        t = _inside(odom[:, 0], lodom)
        own = metrics.resample(t, odom[:, 0], odom[:, 1:4], angle_columns=(2,))
        off = metrics.resample(t, offsets[:, 0], offsets[:, 1:3])
        per[f] = t, metrics.position_error(metrics.resample(t, lodom[:, 0], lodom[:, 1:3]) + off, own[:, :2])
        if ref is not None:
            r = metrics.resample(t, ref[:, 0], ref[:, 1:4], angle_columns=(2,))
            d = own - np.column_stack([r[:, :2] + off, r[:, 2]])
            d[:, 2] = np.angle(np.exp(1j * d[:, 2]))
            terms.append((t, np.sqrt(np.sum(d * d, axis=1))))
    if not per:
        return None
    total = None
    if terms:
        n = min(len(t) for t, _ in terms)
        total = terms[0][0][:n], np.sum([e[:n] for _, e in terms], axis=0)
    return FormationErrors(per, total)


def _at(rows: np.ndarray, t: float) -> np.ndarray:
    """Columns 1-2 (x, y) of rows (t, x, y, ...) interpolated at time ``t``, held outside them."""
    return metrics.resample([t], rows[:, 0], rows[:, 1:3])[0]


def formation_slots(run: Run, t: float) -> dict[str, np.ndarray]:
    """The leader's position and each follower's slot p_0 + Delta_i at time ``t``."""
    assert run.leader is not None
    p0 = _at(_known(run, run.leader, topics.ODOM), t)
    slots = {run.leader: p0}
    for f in run.having(topics.FORMATION_OFFSET, run.followers):
        slots[f] = p0 + _at(_known(run, f, topics.FORMATION_OFFSET), t)
    return slots


def convex_hull(points: np.ndarray) -> np.ndarray:
    """Vertices of the convex hull of (n, 2) points, counter-clockwise (monotone chain)."""
    pts = sorted(map(tuple, np.asarray(points, dtype=float)))
    if len(pts) <= 2:
        return np.array(pts)

    def half(chain: Iterable[tuple[float, float]]) -> list[tuple[float, float]]:
        out: list[tuple[float, float]] = []
        for p in chain:
            while len(out) >= 2 and ((out[-1][0] - out[-2][0]) * (p[1] - out[-2][1])
                                     - (out[-1][1] - out[-2][1]) * (p[0] - out[-2][0])) <= 0:
                out.pop()
            out.append(p)
        return out[:-1]

    return np.array(half(pts) + half(reversed(pts)))


# ---------------------------------------------------------------------------------- plot helpers
def _figure(title: str, nrows: int = 1, ncols: int = 1, *, size: tuple[float, float] = (11.0, 6.5),
            sharex: bool = True, sharey: bool = False) -> tuple[Figure, np.ndarray]:
    """A titled figure with a constrained layout and a flat array of its axes."""
    fig, axes = plt.subplots(nrows, ncols, figsize=size, sharex=sharex, sharey=sharey, squeeze=False,
                             layout="constrained")
    fig.suptitle(title, fontsize=13, fontweight="bold")
    return fig, axes.ravel()


def _style(ax: Axes, ylabel: str, *, xlabel: str = "t [s]", title: str | None = None,
           log: bool = False) -> None:
    """Axis labels with units, a grid, an optional subplot title and log y axis."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title, fontsize=11)
    if log:
        ax.set_yscale("log")
        ax.grid(True, which="minor", alpha=0.12)
    ax.grid(True, which="major", alpha=0.4)


def _bottom_labels_only(axes: Iterable[Axes], used: int, ncols: int = 1) -> None:
    """A grid sharing x whose first ``used`` axes hold plots: hide the rest, and put the time tick
    labels and label on the lowest plot of each column only."""
    for i, ax in enumerate(axes):
        if i >= used:
            ax.set_visible(False)
        elif i + ncols < used:
            ax.set_xlabel("")
        else:
            ax.xaxis.set_tick_params(labelbottom=True)


def _legend(fig: Figure, axes: Iterable[Axes], extra: Sequence[Any] = ()) -> None:
    """One legend for the whole figure, outside on the right, each label once."""
    seen: dict[str, Any] = {}
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            seen.setdefault(label, handle)
    for handle in extra:
        seen.setdefault(handle.get_label(), handle)
    if seen:
        fig.legend(seen.values(), seen.keys(), loc="outside right upper", fontsize=9)


def _band(ax: Axes, level: float, label: str) -> None:
    """The edge of a settling band [0, level]."""
    ax.axhline(level, color="0.45", lw=1.4, ls=(0, (4, 2)), label=label, zorder=1)


def _robot_label(run: Run, robot: str) -> str:
    return f"{robot} (leader)" if robot == run.leader and robot != "leader" else robot


def _plot_robot(ax: Axes, run: Run, robot: str, t: np.ndarray, y: np.ndarray, **kwargs: Any) -> None:
    """One line in the robot's colour, labelled with its name (the leader's a bit thicker)."""
    kwargs.setdefault("lw", 2.0 if robot == run.leader else 1.4)
    ax.plot(t, y, color=run.colours[robot], label=_robot_label(run, robot), **kwargs)


# ------------------------------------------------------------------------------------- figures
def fig_trajectories(run: Run) -> Figure | None:
    """x-y paths of every robot and of R_r, start and end markers, formation slots at a few instants."""
    fig, (ax,) = _figure("Trajectories in the world frame", size=(11.0, 8.0), sharex=False)
    ref = run.get(run.leader, topics.REFERENCE)
    if ref is not None:
        ax.plot(ref[:, 1], ref[:, 2], zorder=4, **REFERENCE_STYLE)
    for robot in run.robots:
        odom, colour = _known(run, robot, topics.ODOM), run.colours[robot]
        _plot_robot(ax, run, robot, odom[:, 1], odom[:, 2], zorder=3)
        ax.plot(*odom[0, 1:3], "o", ms=8, mfc="white", mec=colour, mew=2, zorder=8)
        ax.plot(*odom[-1, 1:3], ">", ms=8, color=colour, mec="white", mew=0.8, zorder=8)
    extra = [Line2D([], [], ls="", marker="o", ms=8, mfc="white", mec="k", mew=2, label="start"),
             Line2D([], [], ls="", marker=">", ms=8, color="k", label="end")]
    if run.leader is not None and run.having(topics.FORMATION_OFFSET, run.followers):
        extra += _draw_snapshots(ax, run)
    ax.set_aspect("equal", adjustable="datalim")
    _style(ax, "y [m]", xlabel="x [m]")
    _legend(fig, [ax], extra)
    return fig


def _draw_snapshots(ax: Axes, run: Run) -> list[Any]:
    """At SNAPSHOTS instants spread over the run: the formation's outline (leader and slots),
    each slot p_0 + Delta_i as a hollow square and each robot's actual position as a dot.
    Returns the legend handles."""
    leader = run.leader
    assert leader is not None
    lodom = _known(run, leader, topics.ODOM)
    shades = matplotlib.colormaps["Purples"](np.linspace(0.55, 1.0, SNAPSHOTS))
    handles: list[Any] = [Line2D([], [], ls="", marker="s", ms=9, mfc="none", mec="k", mew=1.6,
                                 label="slot $p_0 + \\Delta_i$ at $t_k$"),
                          Line2D([], [], ls="", marker="o", ms=5, color="k", label="robot at $t_k$")]
    for tk, shade in zip(np.linspace(lodom[0, 0], lodom[-1, 0], SNAPSHOTS), shades, strict=True):
        slots = formation_slots(run, float(tk))
        hull = convex_hull(np.array(list(slots.values())))
        ax.fill(hull[:, 0], hull[:, 1], fc=(*shade[:3], 0.10), ec=shade, lw=1.6, zorder=1)
        for robot, p in slots.items():
            if robot != run.leader:
                ax.plot(*p, "s", ms=9, mfc="none", mec=run.colours[robot], mew=1.6, zorder=6)
        for robot in run.robots:
            ax.plot(*_at(_known(run, robot, topics.ODOM), float(tk)), "o", ms=5, color=run.colours[robot],
                    mec="white", mew=0.6, zorder=7)
        ax.annotate(f"{tk:.1f} s", cast(tuple[float, float], slots[leader]), xytext=(8, -14),
                    textcoords="offset points", fontsize=9, fontweight="bold", color=shade, zorder=9,
                    bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.8})
        handles.append(Patch(fc=(*shade[:3], 0.10), ec=shade, lw=1.6, label=f"formation at t = {tk:.1f} s"))
    return handles


def fig_tracking_error(run: Run) -> Figure | None:
    """The leader's tracking error x_e, y_e, theta_e and its distance to R_r."""
    te, dist = run.get(run.leader, topics.TRACKING_ERROR), reference_error(run)
    if te is None and dist is None:
        return None
    panels = 2 * (te is not None) + (dist is not None)
    fig, axes = _figure(f"Leader tracking error ({run.leader})", panels, size=(11.0, 2.6 * panels + 1))
    if te is not None:
        axes[0].plot(te[:, 0], te[:, 1], color="tab:blue", label="$x_e$ (along the leader's heading)")
        axes[0].plot(te[:, 0], te[:, 2], color="tab:orange", label="$y_e$ (to its left)")
        axes[0].legend(loc="upper right", fontsize=9)
        _style(axes[0], "$x_e$, $y_e$ [m]", title="position error in the leader's frame")
        axes[1].plot(te[:, 0], te[:, 3], color="tab:red")
        _style(axes[1], "$\\theta_e$ [rad]", title="heading error $\\theta_e$")
        for ax in axes[:2]:
            ax.axhline(0.0, color="k", lw=0.7)
    if dist is not None:
        axes[-1].plot(*dist, color=LEADER_COLOUR)
        axes[-1].set_ylim(bottom=0.0)
        _style(axes[-1], "$|p_0 - p_r|$ [m]", title="distance to the reference $|p_0 - p_r|$")
    _bottom_labels_only(axes, panels)
    return fig


def fig_velocities(run: Run) -> Figure | None:
    """v and omega of every robot (odometry twist) and of R_r."""
    rows = {r: _known(run, r, topics.ODOM)[:, [0, 4, 5]] for r in run.robots}
    return _twist_figure(run, "Velocities (odometry twist)", rows, run.get(run.leader, topics.REFERENCE))


def fig_control_inputs(run: Run) -> Figure | None:
    """Commanded v and omega (cmd_vel) of every robot: slip-compensated, so about mu times the
    velocities they produce."""
    return _twist_figure(run, "Control inputs (cmd_vel, slip-compensated)", run.commands, None,
                         prefix="commanded ")


def _twist_figure(run: Run, title: str, rows: dict[str, np.ndarray], ref: np.ndarray | None,
                  prefix: str = "") -> Figure | None:
    """Two panels, v and omega, one line per robot (rows (t, v, omega)) and R_r if given."""
    if not rows:
        return None
    fig, axes = _figure(title, 2)
    panels = (("v", "m/s", "linear velocity"), ("\\omega", "rad/s", "angular velocity"))
    for col, (ax, (symbol, unit, what)) in enumerate(zip(axes, panels, strict=True), start=1):
        if ref is not None:
            ax.plot(ref[:, 0], ref[:, 3 + col], zorder=3, **REFERENCE_STYLE)
        for robot in (r for r in run.robots if r in rows):
            _plot_robot(ax, run, robot, rows[robot][:, 0], rows[robot][:, col], alpha=0.9)
        _style(ax, f"${symbol}$ [{unit}]", title=prefix + what)
    _bottom_labels_only(axes, 2)
    _legend(fig, axes)
    return fig


def fig_slip(run: Run) -> Figure | None:
    """Per robot (one panel each, in its colour), the estimated per-wheel slip against the truth."""
    robots = run.having(topics.SLIP_ESTIMATE)
    if not robots:
        return None
    ncols = 1 if len(robots) == 1 else 2 if len(robots) <= 4 else 3
    nrows = -(-len(robots) // ncols)
    fig, axes = _figure("Wheel slip ratio: estimate vs truth", nrows, ncols, sharey=True,
                        size=(11.0 if ncols > 1 else 10.0, 2.5 * nrows + 1.3))
    for ax, robot in zip(axes, robots, strict=False):
        est, true = _known(run, robot, topics.SLIP_ESTIMATE), run.get(robot, topics.SLIP_TRUE)
        colour = run.colours[robot]
        ax.plot(est[:, 0], est[:, 1], color=colour, lw=1.8)
        ax.plot(est[:, 0], est[:, 2], color=colour, lw=1.8, ls="-.", alpha=0.75)
        if true is not None:
            ax.plot(true[:, 0], true[:, 1], color="k", lw=1.2, ls="--")
            ax.plot(true[:, 0], true[:, 2], color="0.55", lw=1.2, ls=":")
        _style(ax, "slip ratio $\\mu$ [-]" if ax.get_subplotspec().is_first_col() else "",
               title=_robot_label(run, robot))
        ax.title.set_color(colour)
    _bottom_labels_only(axes, len(robots), ncols)
    _legend(fig, [], [Line2D([], [], color="0.3", lw=1.8, label="estimate left $\\hat\\mu_L$"),
                      Line2D([], [], color="0.3", lw=1.8, ls="-.", label="estimate right $\\hat\\mu_R$"),
                      Line2D([], [], color="k", lw=1.2, ls="--", label="true left $\\mu_L$"),
                      Line2D([], [], color="0.55", lw=1.2, ls=":", label="true right $\\mu_R$"),
                      Patch(fc="none", ec="none", label="(estimates in the robot's colour)")])
    return fig


def fig_observer_errors(run: Run) -> Figure | None:
    """Per follower, the distributed observer's errors on the leader's position, v and omega."""
    errors = {f: err for f in run.followers if (err := observer_errors(run, f)) is not None}
    if not errors:
        return None
    fig, axes = _figure("Observer errors on the leader's state", 3,
                        size=(11.0, 8.5))
    panels = (("$|\\hat p - p_0|$ [m]", "position"), ("$|\\hat v - v_0|$ [m/s]", "linear velocity"),
              ("$|\\hat\\omega - \\omega_0|$ [rad/s]", "angular velocity"))
    for col, (ax, (ylabel, what)) in enumerate(zip(axes, panels, strict=True)):
        for f, (t, e) in errors.items():
            _plot_robot(ax, run, f, t, np.where(e[:, col] > 0.0, e[:, col], np.nan), alpha=0.9)
        _band(ax, report.OBSERVER_BAND, f"settling band {report.OBSERVER_BAND:g}")
        ax.axvspan(0.0, report.OBSERVER_START_S, color="0.5", alpha=0.1, lw=0,
                   label=f"t < {report.OBSERVER_START_S:g} s (not in RMS)")
        _style(ax, ylabel, title=what, log=True)
    _bottom_labels_only(axes, 3)
    _legend(fig, axes)
    return fig


def fig_formation_errors(run: Run) -> Figure | None:
    """Per follower |e_i(t)| with the 5 cm band, and the total formation error E(t)."""
    errors = formation_errors(run)
    if errors is None:
        return None
    panels = 1 + (errors.total is not None)
    fig, axes = _figure("Formation errors", panels, size=(11.0, 3.6 * panels + 1))
    for f, (t, e) in errors.per_follower.items():
        _plot_robot(axes[0], run, f, t, e)
    band_cm = report.FORMATION_BAND_M * 100
    _band(axes[0], report.FORMATION_BAND_M, f"{band_cm:.0f} cm band")
    _style(axes[0], "$|e_i|$ [m]", title="$|e_i(t)| = |p_0 + \\Delta_i - p_i|$ per follower", log=True)
    if errors.total is not None:
        n = len(errors.per_follower)
        axes[1].plot(*errors.total, color="tab:purple", lw=2.0, label="total E(t)")
        _band(axes[1], report.FORMATION_BAND_M * n, f"{n} x {band_cm:.0f} cm band")
        _style(axes[1], "E(t) [m and rad]", log=True, title="total error against the reference "
               "$E(t) = \\sum_i |(p_i - p_r - \\Delta_i,\\ \\theta_i - \\theta_r)|$ (SPEC 6)")
    _bottom_labels_only(axes, panels)
    _legend(fig, axes)
    return fig


def has_slip_map(bag_dir: Path) -> bool:
    """Whether the bag has a robot's slip map (``/<robot>/slip_map``, issue 28)."""
    return topics.SLIP_MAP_TYPE in bag_topics(bag_dir).values()


def _map_extent(grid: Any, known: np.ndarray) -> tuple[float, float, float, float]:
    """(x0, x1, y0, y1) [m] of the cells ``known`` (a mask over the grid), widened by
    SLIP_MAP_MARGIN_CELLS cells and kept inside the grid."""
    ix, iy = np.nonzero(known)[0] % grid.columns, np.nonzero(known)[0] // grid.columns
    pad, x_min, y_min, cell = SLIP_MAP_MARGIN_CELLS, grid.x_m[0], grid.y_m[0], grid.cell_m
    return (max(grid.x_m[0], x_min + (ix.min() - pad) * cell),
            min(grid.x_m[1], x_min + (ix.max() + 1 + pad) * cell),
            max(grid.y_m[0], y_min + (iy.min() - pad) * cell),
            min(grid.y_m[1], y_min + (iy.max() + 1 + pad) * cell))


def fig_slip_map(run: Run) -> Figure | None:
    """The run's merged slip map (:func:`bringup_scripts.bringup.slip_maps.merged_map`: every
    robot's last map merged), one panel per wheel side: the known cells coloured by their slip
    (unknown cells blank), every robot's path over it. None without a map in the bag or with a
    map that knows no cell."""
    if not has_slip_map(run.bag_dir):
        return None
    try:
        merged, grid, t_s = slip_maps.merged_map(run.bag_dir)
    except slip_maps.SlipMapError:  # maps on different grids: no figure, like missing topics
        return None
    known = np.isfinite(merged.variance)  # (cells, 2): per wheel side
    if not known.any():
        return None
    x0, x1, y0, y1 = _map_extent(grid, known.any(axis=1))
    values = merged.slip[known]
    low, high = float(values.min()), float(values.max())
    if high - low < 1e-3:  # one slip everywhere: a readable colour scale around it
        low, high = low - 0.05, high + 0.05
    norm = Normalize(low, high)
    cmap = matplotlib.colormaps[SLIP_MAP_COLORMAP]
    fig, axes = _figure(f"Merged slip map at t = {t_s:.1f} s ({int(known.any(axis=1).sum())} "
                        f"cells of {grid.cell_m:g} m known) and the trajectories", 1, 2,
                        size=(13.0, 6.5), sharex=True, sharey=True)
    image = None
    for side, (ax, name) in enumerate(zip(axes, ("left", "right"), strict=True)):
        slips = np.ma.masked_where(~known[:, side], merged.slip[:, side])
        image = ax.imshow(slips.reshape(grid.rows, grid.columns), origin="lower", cmap=cmap,
                          norm=norm, extent=(*grid.x_m, *grid.y_m), interpolation="nearest",
                          zorder=1)
        for robot in run.robots:
            odom = _known(run, robot, topics.ODOM)
            _plot_robot(ax, run, robot, odom[:, 1], odom[:, 2], lw=1.3 if robot == run.leader else 1.0,
                        zorder=3)
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal")
        _style(ax, "y [m]" if side == 0 else "", xlabel="x [m]",
               title=f"{name} wheel side $\\mu_{name[0].upper()}$ ({int(known[:, side].sum())} cells known)")
    assert image is not None
    fig.colorbar(image, ax=list(axes), label="slip ratio $\\mu$ [-] (blank: unknown)", shrink=0.85)
    _legend(fig, axes)
    return fig


FIGURES: list[tuple[str, Callable[[Run], Figure | None], str]] = [
    ("trajectories.png", fig_trajectories,
     "x-y paths of every robot and of the reference (dashed); formation slots at a few instants"),
    ("tracking_error.png", fig_tracking_error,
     "the leader's tracking error (x_e, y_e, theta_e) and its distance to the reference"),
    ("velocities.png", fig_velocities, "v and omega of every robot (odometry) and of the reference"),
    ("slip.png", fig_slip, "per-wheel slip estimates against the true slip, one panel per robot"),
    ("observer_errors.png", fig_observer_errors,
     "each follower's observer error on the leader's position, v and omega"),
    ("formation_errors.png", fig_formation_errors, "per-follower formation error |e_i| and the total E(t)"),
    ("control_inputs.png", fig_control_inputs, "commanded v and omega (cmd_vel) of every robot"),
    ("slip_map.png", fig_slip_map,
     "the run's merged slip map per wheel side (known cells; blank: unknown) under the trajectories"),
]


# ------------------------------------------------------------------------------------- summary
def _fmt(value: Any, digits: int = 4) -> str:
    """A metric for a table cell: fixed decimals, '-' for missing or NaN."""
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return "-"
    return f"{value:.{digits}f}" if isinstance(value, float) else str(value)


def _table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
    """A markdown table of already formatted cells, then a blank line."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return lines + ["| " + " | ".join(row) + " |" for row in rows] + [""]


def _key_metrics(result: dict[str, Any]) -> list[tuple[str, str]]:
    """(metric, formatted value) rows of the run-level metrics present in ``result``."""
    rows = [("simulated duration [s]", _fmt(result["duration_s"], 1))]
    for label, key in (("leader", "leader"), ("leader tracking RMSE [m]", "leader_rmse_m"),
                       ("leader tracking RMSE after 10 s [m]", "leader_rmse_after_10s_m"),
                       ("leader max tracking error [m]", "leader_max_error_m"),
                       ("leader final tracking error [m]", "leader_final_error_m"),
                       ("formation pooled RMSE [m]", "formation_rmse_m"),
                       ("formation pooled RMSE after 10 s [m]", "formation_rmse_after_10s_m")):
        if key in result:
            rows.append((label, _fmt(result[key])))
    total = result.get("total_formation_error")
    if total:
        rows += [(f"E(t) {stat}", _fmt(total[stat], 3)) for stat in ("mean", "max", "final")]
        rows.append(("E(t) settling time [s]", _fmt(total["settling_time_s"], 1)))
    return rows


def _follower_rows(result: dict[str, Any]) -> list[tuple[str, ...]]:
    """Per follower: formation RMSE (all, after 10 s), 5 cm settling time, observer RMS after 2 s."""
    rows: list[tuple[str, ...]] = []
    for f, rmse in result.get("follower_rmse_m", {}).items():
        obs = result["observer_error"][f]
        rows.append((f, _fmt(rmse), _fmt(result["follower_rmse_after_10s_m"][f]),
                     _fmt(result["formation_settling_time_s"][f], 1),
                     *(_fmt(obs[f"{q}_rms_after_2s"]) for q in ("position_m", "v_m_s", "omega_rad_s"))))
    return rows


def _slip_rows(result: dict[str, Any]) -> list[tuple[str, ...]]:
    """Per robot: final slip estimate and truth per wheel, 2 % settling time."""
    rows: list[tuple[str, ...]] = []
    for robot, est in result["slip_estimate"].items():
        true = result["slip_true"].get(robot, {})
        rows.append((robot, _fmt(est["left"], 3), _fmt(est["right"], 3), _fmt(true.get("left"), 3),
                     _fmt(true.get("right"), 3), _fmt(result["slip_settling_time_s"].get(robot), 1)))
    return rows


def summary_markdown(result: dict[str, Any], figures: Sequence[Path]) -> str:
    """The key metrics of ``report.compute`` as markdown tables, then a link to every figure."""
    lines = [f"# Run summary: {Path(result['bag']).name}", "",
             f"Bag `{result['bag']}`; robots: {', '.join(result['robots'])}.", "", "## Key metrics", ""]
    lines += _table(("metric", "value"), _key_metrics(result))
    if followers := _follower_rows(result):
        lines += ["## Followers", ""]
        lines += _table(("follower", "RMSE [m]", "RMSE after 10 s [m]", "within 5 cm from [s]",
                         "observer position RMS [m]", "observer v RMS [m/s]",
                         "observer omega RMS [rad/s]"), followers)
    if slips := _slip_rows(result):
        lines += ["## Slip ratio (final values)", ""]
        lines += _table(("robot", "estimate left", "estimate right", "true left", "true right",
                         "within 2 % from [s]"), slips)
    descriptions = {name: text for name, _, text in FIGURES}
    lines += ["## Figures", ""]
    lines += [f"- [{p.name}]({p.name}): {descriptions.get(p.name, '')}" for p in figures] + [""]
    lines += [f"![{p.stem}]({p.name})\n" for p in figures]
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------- entry
def write_figures(bag_dir: Path | str, out_dir: Path | str) -> list[Path]:
    """Write every figure the bag has the topics for, and ``summary.md``, into ``out_dir``.

    Returns the paths written: the PNGs in :data:`FIGURES` order, then the summary. Raises
    :class:`bringup_scripts.report.metrics.ReportError` for a bag without any ``/<robot>/odom``.
    """
    bag_dir, out_dir = Path(bag_dir), Path(out_dir)
    result = report.compute(bag_dir)
    run = load_run(bag_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for name, make, _ in FIGURES:
        fig = make(run)
        if fig is None:
            continue
        try:
            fig.savefig(out_dir / name, dpi=DPI)
        finally:
            plt.close(fig)
        written.append(out_dir / name)
    summary = out_dir / SUMMARY
    summary.write_text(summary_markdown(result, written), encoding="utf-8")
    return [*written, summary]
