"""The figures of a walk: titles, labelled axes with units, legends outside the data, and an
animation that shows the start and a stretch on the full roughness (issue #15, part 5)."""

from __future__ import annotations

import numpy as np
import pytest

from bipedsym import Params
from bipedsym.pipeline import dataset
from bipedsym.pipeline import figures as plots

#: A short walk whose ground is fully rough from 3.6 m on (flat for 0.5 m); the view is wholly on it after ~7 s.
SHORT = dataset.DatasetSettings(duration=8.0, flat_until=0.5, min_speed_fraction=0.5)


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    traj, terrain, meta = dataset.make_walk(SHORT)
    path = dataset.write(tmp_path_factory.mktemp("walk") / "walk.npz", traj, terrain, meta)
    return dataset.load(path)


@pytest.fixture
def saved(monkeypatch):
    """The figures `save` is given, inspected before they are written and closed."""
    figures = []
    real = plots.save

    def keep(fig, path, **kwargs):
        figures.append(fig)
        fig.canvas.draw()  # lay out, so that legends and axes have their final places
        snapshot = {"fig": fig, "axes": list(fig.axes), "legends": list(fig.legends),
                    "renderer": fig.canvas.get_renderer()}
        figures[-1] = snapshot
        snapshot["boxes"] = [(ax.get_window_extent(), [ln.get_window_extent(snapshot["renderer"])
                                                      for ln in fig.legends]) for ax in fig.axes]
        return real(fig, path, **kwargs)

    monkeypatch.setattr(plots, "save", keep)
    return figures


def test_walk_title_names_seed_and_roughness(walk):
    assert plots.walk_title(walk.meta) == "bipedsym: 8 s walk, seed 0, roughness 2 cm at 3.6 m"


def test_fig4_and_fig5_have_titles_units_and_marks_outside_the_data(walk, saved, tmp_path):
    marks = plots._terrain_marks(walk.t, walk.q, walk.meta["terrain"])
    assert list(marks) == ["roughness starts (0.5 m)", "full roughness, 2 cm (3.6 m)"]
    assert 0 < marks["roughness starts (0.5 m)"] < marks["full roughness, 2 cm (3.6 m)"] < SHORT.duration
    plots.fig4_moments(walk.t, walk.M, tmp_path / "fig4.png", marks=marks, subtitle=plots.walk_title(walk.meta))
    plots.fig5_coordinates(walk.t, walk.q, tmp_path / "fig5.png", marks=marks)
    assert (tmp_path / "fig4.png").stat().st_size > 0 and (tmp_path / "fig5.png").stat().st_size > 0
    for shot, title in zip(saved, ("Fig. 4", "Fig. 5"), strict=True):
        axes = shot["axes"]
        assert axes[0].get_title().startswith(title)
        assert axes[-1].get_xlabel() == "t [s]"
        for ax in axes:
            assert ax.get_ylabel().endswith(("[N m]", "[m]", "[rad]")), ax.get_ylabel()
            assert ax.get_legend() is None  # no legend over the data ...
        (legend,) = shot["legends"]  # ... one for the figure, below the panels
        assert [t.get_text() for t in legend.get_texts()] == list(marks)
        box = legend.get_window_extent(shot["renderer"])
        assert all(box.y1 <= ax.get_window_extent().y0 for ax in axes)
    assert "seed 0" in saved[0]["axes"][0].get_title()


def test_walk_clips_cover_the_start_and_the_full_roughness(walk):
    terrain = walk.meta["terrain"]
    clips = plots.walk_clips(walk.q, walk.t, terrain, seconds=0.5)
    (label0, first0, stop0), (label1, first1, stop1) = clips
    assert (first0, stop0) == (0, 100) and "start" in label0
    assert "full roughness" in label1 and stop1 - first1 == 100 and first1 >= stop0
    assert walk.q[first1, 0] - plots.HALF_WIDTH >= terrain["amplitude_at"]
    assert plots.roughness_at(walk.q[first1, 0] - plots.HALF_WIDTH, terrain) == pytest.approx(terrain["amplitude"])
    assert plots.roughness_at([0.0, terrain["flat_until"]], terrain) == pytest.approx([0.0, 0.0])
    # A walk that never reaches the full roughness ends on its last stretch instead.
    never = {**terrain, "amplitude_at": 1e3}
    assert plots.walk_clips(walk.q, walk.t, never, seconds=0.5)[1][1:] == (len(walk.q) - 100, len(walk.q))


def test_animation_frames_show_the_start_then_the_rough_stretch(walk):
    terrain = walk.meta["terrain"]
    clips = plots.walk_clips(walk.q, walk.t, terrain, seconds=0.5)
    fig, draw, n = plots.animation_frames(walk.q, walk.terrain, Params(), clips=clips, every=10, t=walk.t,
                                          title=plots.walk_title(walk.meta))
    try:
        assert n == 20
        ax, strip = fig.axes
        assert fig._suptitle.get_text() == plots.walk_title(walk.meta)
        assert ax.get_ylabel() == "y [m]" and strip.get_xlabel() == "x [m]" and "[cm]" in strip.get_ylabel()
        assert ax.get_aspect() == 1.0  # the robot and the ground in true proportion
        legend = ax.get_legend()
        assert [t.get_text() for t in legend.get_texts()] == ["torso", "left leg", "right leg", "ground"]
        colours = {t.get_text(): h.get_color() for t, h in zip(legend.get_texts(), legend.legend_handles, strict=True)}
        assert colours["left leg"] != colours["right leg"]
        fig.canvas.draw()
        assert legend.get_window_extent().x0 >= ax.get_window_extent().x1  # beside the view, not over it
        assert np.isclose(ax.get_position().x0, strip.get_position().x0)
        assert np.isclose(ax.get_position().width, strip.get_position().width)
        seen = []
        for i in range(n):
            artists = draw(i)
            lo, hi = ax.get_xlim()
            assert hi - lo == pytest.approx(2 * plots.HALF_WIDTH)
            stamp = next(a for a in artists if hasattr(a, "get_text") and "t =" in a.get_text()).get_text()
            seen.append((lo, hi, ax.get_title(), stamp))
        assert seen[0][1] < terrain["flat_until"] + plots.HALF_WIDTH + 0.5 and "start" in seen[0][2]
        assert seen[0][3].startswith(f"t = {walk.t[0]:6.2f} s")
        assert all(lo >= terrain["amplitude_at"] for lo, _, _, _ in seen[10:])
        assert all("full roughness" in title for _, _, title, _ in seen[10:])
        assert "x = " in seen[-1][3] and " m" in seen[-1][3]
    finally:
        plots.plt.close(fig)


def test_walk_figures_write_their_files_and_a_small_gif(walk, tmp_path, monkeypatch):
    monkeypatch.setattr(plots, "walk_clips", lambda q, t, meta: [("start", 0, 40), ("rough", len(q) - 40, len(q))])
    paths = plots.walk_figures(walk, Params(), tmp_path)
    assert [p.name for p in paths] == ["fig4_moments.png", "fig5_coordinates.png", "walk.gif"]
    assert paths[2].read_bytes()[:6] == b"GIF89a" and paths[2].stat().st_size < 200_000
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in paths)  # no temporaries left


def test_gait_animation_on_flat_ground_needs_no_clips(tmp_path):
    q = np.tile([0.0, 1.2, 0.0, 0.3, -0.3, 0.2, 0.2], (5, 1))
    q[:, 0] = np.linspace(0, 0.4, 5)
    path = plots.animation(q, np.array([[-1.0, 0.0], [2.0, 0.0]]), Params(), tmp_path / "gait.gif", every=1,
                           seconds=None, fps=20)
    assert path.read_bytes()[:6] == b"GIF89a"
