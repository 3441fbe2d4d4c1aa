"""Figures and summary of ``bringup_scripts.report.plots`` from real recorded bags (short lockstep runs),
and the slip map figure from a synthetic bag with maps (the golden triangle's messages and maps
written beside them: tests/conftest.py ``write_map_bag``)."""
from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import matplotlib.image as mpimg
import matplotlib.pyplot as plt
import numpy as np
import pytest
from conftest import swarm, write_map_bag
from matplotlib.colors import same_color
from matplotlib.figure import Figure

from bringup_scripts.bringup import slip_maps
from bringup_scripts.report import golden
from bringup_scripts.report import metrics as report
from bringup_scripts.report import plots  # selects the Agg backend
from bringup_scripts.testing import next_domain

# module fixtures (recorded runs) made once: one pytest-xdist worker takes the module
pytestmark = [pytest.mark.graph, pytest.mark.xdist_group("plots_bags")]

ALL_FIGURES = {"trajectories.png", "tracking_error.png", "velocities.png", "slip.png",
               "observer_errors.png", "formation_errors.png", "control_inputs.png"}
LEADER_FIGURES = {"trajectories.png", "tracking_error.png", "velocities.png", "slip.png",
                  "control_inputs.png"}
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _record(tmp_path_factory: pytest.TempPathFactory, topology: str, seconds: int, name: str) -> Path:
    """Record a lockstep run of ``topology`` through the CLI on a domain of this test run."""
    out = tmp_path_factory.mktemp(f"{name}_runs")
    proc = swarm("run", topology, "--duration", str(seconds), "--lockstep", "--out", str(out),
                 "--name", name, "--quiet", domain=next_domain())
    assert proc.returncode == 0, proc.stderr
    return out / name


@pytest.fixture(scope="module")
def triangle_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Paper Part 2: leader and three followers, 8 s."""
    return _record(tmp_path_factory, "triangle.yaml", 8, "tri")


@pytest.fixture(scope="module")
def leader_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Paper Part 1: the leader alone, 6 s."""
    return _record(tmp_path_factory, "leader.yaml", 6, "leader")


@pytest.fixture(scope="module")
def map_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The golden triangle's messages with the leader's and f1's slip maps (no graph run)."""
    return write_map_bag(tmp_path_factory.mktemp("map_bag") / "map")


@pytest.fixture(scope="module")
def triangle_plots(triangle_bag: Path, tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    return plots.write_figures(str(triangle_bag), str(tmp_path_factory.mktemp("tri_plots")))


def _names(paths: list[Path]) -> set[str]:
    return {p.name for p in paths if p.suffix == ".png"}


def _assert_valid_png(path: Path) -> None:
    """A real PNG of a readable size whose pixels are not all the same."""
    assert path.read_bytes()[:8] == PNG_MAGIC, path
    assert path.stat().st_size > 20_000, path
    image = mpimg.imread(path)
    assert image.ndim == 3 and image.shape[2] in (3, 4), (path, image.shape)
    height, width = image.shape[:2]
    assert 500 <= width <= 2500 and 400 <= height <= 2500, (path, image.shape)
    assert float(np.var(image[..., :3])) > 0.0, path


def test_every_figure_is_written_as_a_valid_png(triangle_plots: list[Path]) -> None:
    assert _names(triangle_plots) == ALL_FIGURES
    assert triangle_plots[-1].name == plots.SUMMARY
    assert all(p.is_file() for p in triangle_plots)
    for path in triangle_plots:
        if path.suffix == ".png":
            _assert_valid_png(path)


def test_summary_links_every_figure_and_has_the_leader_rmse(triangle_bag: Path,
                                                             triangle_plots: list[Path]) -> None:
    text = triangle_plots[-1].read_text(encoding="utf-8")
    for name in ALL_FIGURES:
        assert f"]({name})" in text, name
    result = report.compute(triangle_bag)
    assert f"| {result['leader_rmse_m']:.4f} |" in text
    assert f"| {result['formation_rmse_m']:.4f} |" in text
    for follower in ("f1", "f2", "f3"):
        assert f"| {follower} |" in text


def test_each_robot_has_one_colour_in_every_figure(triangle_bag: Path) -> None:
    run = plots.load_run(triangle_bag)
    assert run.robots[0] == run.leader == "leader"
    assert run.followers == ["f1", "f2", "f3"]
    assert len({str(c) for c in run.colours.values()}) == len(run.robots)
    # the slip map figure needs maps (this bag has none): its colours are judged on a bag with them
    makers = [fig_for for _, fig_for, _ in plots.FIGURES if fig_for is not plots.fig_slip_map]
    for make in makers:
        fig = make(run)
        assert fig is not None, make.__name__
        try:
            for ax in fig.axes:
                for line in ax.get_lines():
                    if line.get_label() in run.colours:
                        assert same_color(line.get_color(), run.colours[line.get_label()]), \
                            (make.__name__, line.get_label())
        finally:
            plt.close(fig)


def test_the_plotted_series_are_the_ones_the_report_measures(triangle_bag: Path) -> None:
    result, run = report.compute(triangle_bag), plots.load_run(triangle_bag)
    t, dist = plots.reference_error(run)
    assert np.sqrt(np.mean(dist**2)) == pytest.approx(result["leader_rmse_m"], rel=1e-12)
    errors = plots.formation_errors(run)
    for f, (_, e) in errors.per_follower.items():
        assert np.sqrt(np.mean(e**2)) == pytest.approx(result["follower_rmse_m"][f], rel=1e-12)
    total = errors.total[1]
    assert (total.mean(), total.max(), total[-1]) == pytest.approx(
        tuple(result["total_formation_error"][k] for k in ("mean", "max", "final")), rel=1e-12)
    for f in run.followers:
        t, e = plots.observer_errors(run, f)
        late = t >= report.OBSERVER_START_S
        obs = result["observer_error"][f]
        assert np.sqrt(np.mean(e[late] ** 2, axis=0)) == pytest.approx(
            [obs[f"{q}_rms_after_2s"] for q in ("position_m", "v_m_s", "omega_rad_s")], rel=1e-12)


def test_a_leader_only_bag_has_no_observer_or_formation_figures(leader_bag: Path, tmp_path: Path) -> None:
    written = plots.write_figures(leader_bag, tmp_path)
    assert _names(written) == LEADER_FIGURES
    for path in written[:-1]:
        _assert_valid_png(path)
    text = (tmp_path / plots.SUMMARY).read_text(encoding="utf-8")
    assert f"| {report.compute(leader_bag)['leader_rmse_m']:.4f} |" in text
    assert "## Followers" not in text


def _without(predicate: Callable[[str], bool]) -> Callable[[Path], dict[str, np.ndarray]]:
    """``report.load_series`` minus the topics ``predicate`` selects."""
    original = report.load_series

    def load(bag_dir: Path) -> dict[str, np.ndarray]:
        return {topic: rows for topic, rows in original(bag_dir).items() if not predicate(topic)}

    return load


@pytest.mark.parametrize(("dropped", "expected"), [
    pytest.param(lambda t: t.endswith("/slip_true"), ALL_FIGURES, id="no-slip_true"),
    pytest.param(lambda t: t == "/f2/slip_true", ALL_FIGURES, id="one-real-driver"),
    pytest.param(lambda t: t == "/leader/reference", ALL_FIGURES, id="no-reference"),
    pytest.param(lambda t: t in ("/leader/reference", "/leader/tracking_error"),
                 ALL_FIGURES - {"tracking_error.png"}, id="no-reference-no-tracking"),
    pytest.param(lambda t: t.endswith(("/slip_estimate", "/slip_true")), ALL_FIGURES - {"slip.png"},
                 id="no-slip"),
    pytest.param(lambda t: t.endswith("/formation_offset"), ALL_FIGURES - {"formation_errors.png"},
                 id="no-formation_offset"),
])
def test_missing_topics_skip_only_the_figures_that_need_them(
        triangle_bag: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        dropped: Callable[[str], bool], expected: set[str]) -> None:
    monkeypatch.setattr(report, "load_series", _without(dropped))
    # which figures are made is judged here, how they render above: no rasterising
    monkeypatch.setattr(Figure, "savefig", lambda self, path, **_: Path(path).write_bytes(PNG_MAGIC))
    written = plots.write_figures(triangle_bag, tmp_path)
    assert _names(written) == expected
    assert all(p.read_bytes() == PNG_MAGIC for p in written[:-1])
    text = (tmp_path / plots.SUMMARY).read_text(encoding="utf-8")
    assert all(f"]({name})" in text for name in expected)


def test_convex_hull_keeps_the_outline_only() -> None:
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5], [0.5, 0.0]])
    hull = plots.convex_hull(square)
    assert {tuple(p) for p in hull} == {(0, 0), (1, 0), (1, 1), (0, 1)}
    assert len(plots.convex_hull(np.array([[0, 0], [2, 1]]))) == 2


def test_the_slip_map_figure_is_written_for_a_bag_with_maps_and_not_without(
        map_bag: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    written = plots.write_figures(map_bag, tmp_path / "map")
    assert _names(written) == ALL_FIGURES | {"slip_map.png"}
    _assert_valid_png(tmp_path / "map" / "slip_map.png")
    assert "](slip_map.png): the run's merged slip map" in (tmp_path / "map" / plots.SUMMARY).read_text()
    # the same run without its maps: every other figure, no slip map (and no error)
    bare = golden.GOLDEN_DIR / "triangle"
    assert not plots.has_slip_map(bare) and plots.has_slip_map(map_bag)
    monkeypatch.setattr(Figure, "savefig", lambda self, path, **_: Path(path).write_bytes(PNG_MAGIC))
    written = plots.write_figures(bare, tmp_path / "bare")
    assert _names(written) == ALL_FIGURES
    assert "slip_map" not in (tmp_path / "bare" / plots.SUMMARY).read_text()


def test_the_slip_map_figure_colours_the_known_cells_of_the_merged_map_only(map_bag: Path) -> None:
    run = plots.load_run(map_bag)
    merged, grid, _ = slip_maps.merged_map(map_bag)
    known = np.isfinite(merged.variance)
    assert 0 < known[:, 1].sum() < known[:, 0].sum()  # the right side knows fewer cells
    fig = plots.fig_slip_map(run)
    assert fig is not None
    try:
        panels = [ax for ax in fig.axes if ax.get_images()]
        assert len(panels) == 2 and len(fig.axes) == 3  # left, right and one colorbar
        centres = np.column_stack(grid.centre(np.nonzero(known.any(axis=1))[0]))
        for side, ax in enumerate(panels):
            data = ax.get_images()[0].get_array()
            assert data.shape == (grid.rows, grid.columns)
            mask = np.ma.getmaskarray(data).ravel()
            assert np.array_equal(mask, ~known[:, side])  # unknown cells blank, known ones coloured
            assert np.array_equal(data.compressed(), merged.slip[known[:, side], side])
            (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
            assert x0 < centres[:, 0].min() and centres[:, 0].max() < x1
            assert y0 < centres[:, 1].min() and centres[:, 1].max() < y1
            assert x1 - x0 < 0.5 * (grid.x_m[1] - grid.x_m[0])  # the known cells, not the grid
            lines = {line.get_label(): line for line in ax.get_lines()}
            assert set(lines) == set(run.robots)
            for robot, line in lines.items():
                assert same_color(line.get_color(), run.colours[robot]), robot
                assert line.get_linewidth() <= 1.5
        assert {round(float(v), 6) for v in panels[0].get_images()[0].get_array().compressed()} == {1.2, 1.5}
    finally:
        plt.close(fig)
