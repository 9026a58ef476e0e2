"""jaxgran.plotting.animate (GIF, MP4, inline HTML) and force_chains on hand-made records."""

import numpy as np
import pytest

import jaxgran as jg
from jaxgran import plotting

R = 5e-4


@pytest.fixture
def run():
    scene = jg.Scene(radius=np.full(2, R), mass=np.full(2, 1e-6), walls=jg.Walls(left=0.0, right=4e-3, bottom=0.0))
    t = np.array([0.0, 1e-3, 2e-3])
    x = np.array([[[1e-3, R], [2e-3, 1.5e-3]]] * 3) + np.array([0.0, 1e-4])[None, None] * np.arange(3)[:, None, None]
    rec = {"t": t, "t_bins": t, "x": x, "v": np.ones((3, 2, 2)), "omega": np.zeros((3, 2)),
           "impacts": np.ones((2, 2), np.int32),
           "contact_frame": np.array([1, 2, 2], np.int32), "contact_i": np.array([0, 0, 0], np.int32),
           "contact_j": np.array([1, 1, -3], np.int32), "contact_n": np.array([[0.6, -0.8], [0.6, -0.8], [0, 1.0]]),
           "contact_pn": np.array([1e-6, 2e-6, 4e-6]), "contact_pt": np.zeros(3)}
    return scene, rec


def test_animate_writes_a_gif_with_one_image_per_frame(run, tmp_path):
    from PIL import Image

    scene, rec = run
    path = plotting.animate(scene, rec, tmp_path / "movies" / "run.gif", color_by="impacts")
    with Image.open(path) as im:
        assert im.format == "GIF" and im.n_frames == 3
    assert sorted(p.name for p in (tmp_path / "movies").iterdir()) == ["run.gif"]   # no temporary left


@pytest.mark.skipif(plotting.ffmpeg_path() is None, reason="no ffmpeg (pip install imageio-ffmpeg)")
def test_animate_writes_an_mp4_when_ffmpeg_is_there(run, tmp_path):
    scene, rec = run
    path = plotting.animate(scene, rec, tmp_path / "run", frames=[0, 2])
    assert path.endswith(".mp4")
    head = open(path, "rb").read(12)
    assert head[4:8] == b"ftyp"       # an ISO media (MP4) file


def test_animate_without_a_path_returns_an_inline_html_animation(run):
    scene, rec = run
    html = plotting.animate(scene, rec, None, color_by="spin")
    text = html if isinstance(html, str) else html.data
    assert "<script" in text and "animation" in text.lower()


def test_animate_rejects_an_unknown_colouring(run, tmp_path):
    scene, rec = run
    with pytest.raises(ValueError, match="color_by"):
        plotting.animate(scene, rec, tmp_path / "a.gif", color_by="temperature")


def test_animate_rejects_an_unknown_movie_format(run, tmp_path):
    scene, rec = run
    with pytest.raises(ValueError, match=".avi"):
        plotting.animate(scene, rec, tmp_path / "a.avi")


def test_force_chains_line_width_is_proportional_to_the_normal_impulse(run):
    scene, rec = run
    ax = plotting.force_chains(scene, rec, 2, max_width=4.0)
    lines = ax.collections[-1]
    np.testing.assert_allclose(lines.get_linewidths(), [2.0, 4.0])


def test_force_chains_join_pair_centres_and_reach_the_wall_at_the_contact_point(run):
    scene, rec = run
    seg, pn = plotting.chain_segments(scene, rec, 2)
    x = rec["x"][2]
    np.testing.assert_allclose(seg[0], [x[0], x[1]])
    np.testing.assert_allclose(seg[1], [x[0], x[0] - [0.0, R]])
    np.testing.assert_array_equal(pn, [2e-6, 4e-6])


def test_animated_file_has_the_usual_permissions(run, tmp_path):
    import os
    scene, rec = run
    path = plotting.animate(scene, rec, tmp_path / "run.gif")
    umask = os.umask(0)
    os.umask(umask)
    assert os.stat(path).st_mode & 0o777 == 0o666 & ~umask


def test_show_outside_a_notebook_writes_the_figure_to_the_named_directory(run, tmp_path):
    scene, rec = run
    ax = plotting.force_chains(scene, rec, 1)
    path = plotting.show(ax, "chains", str(tmp_path / "figs"))
    assert path == str(tmp_path / "figs" / "chains.png")
    assert open(path, "rb").read(8) == b"\x89PNG\r\n\x1a\n"


def test_show_rejects_a_name_with_a_directory(run, tmp_path):
    scene, rec = run
    with pytest.raises(ValueError, match="name"):
        plotting.show(plotting.new_axes(), "a/b", str(tmp_path))


def test_show_in_a_notebook_displays_the_figure_as_png(run, monkeypatch):
    display = pytest.importorskip("IPython.display")
    shown = []
    monkeypatch.setattr(plotting, "in_notebook", lambda: True)
    monkeypatch.setattr(display, "display", lambda obj: shown.append(obj))
    monkeypatch.delenv("JAXGRAN_OUT", raising=False)
    scene, rec = run
    assert plotting.show(plotting.force_chains(scene, rec, 1), "chains") is None    # nothing written
    assert len(shown) == 1 and shown[0].data[:8] == b"\x89PNG\r\n\x1a\n"
