"""``jaxgran paper --animate`` writes one movie per run."""

from jaxgran import cli, plotting


def test_paper_animate_writes_a_movie_of_the_run(tmp_path, capsys):
    assert cli.main(["paper", "--figure", "2", "--engine", "ed", "--n", "120", "--t-end", "0.003",
                     "--out", str(tmp_path), "--quiet", "--animate"]) == 0
    suffix = ".mp4" if plotting.ffmpeg_path() else ".gif"
    movie = tmp_path / f"run-b-ed{suffix}"
    assert movie.stat().st_size > 1000
    assert str(movie) in capsys.readouterr().out
