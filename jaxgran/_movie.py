"""``animate``: a run as a movie (MP4 with ffmpeg, else GIF) or an inline HTML animation."""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile

import numpy as np

from .records import need

__all__ = ["animate", "ffmpeg_path", "draw_particles", "draw_walls", "frame_limits"]


def ffmpeg_path():
    """The ffmpeg executable matplotlib can use: on PATH, else the one that the
    ``imageio-ffmpeg`` package ships (``pip install "jaxgran[notebooks]"``), else None."""
    exe = shutil.which("ffmpeg")
    if exe:
        return exe
    try:
        import imageio_ffmpeg
    except ImportError:
        return None
    try:
        return imageio_ffmpeg.get_ffmpeg_exe()
    except RuntimeError:  # pragma: no cover - the package without its binary
        return None


def frame_limits(scene, x, r, pad=0.03):
    """(xlim, ylim) in m covering every frame of x (F, N, 2) and the walls."""
    walls = scene.walls
    lo = np.nanmin(x - r[:, None], axis=(0, 1))
    hi = np.nanmax(x + r[:, None], axis=(0, 1))
    for k, (a, b) in enumerate(((walls.left, walls.right), (walls.bottom, walls.top))):
        if a is not None:
            lo[k] = min(lo[k], a)
        if b is not None:
            hi[k] = max(hi[k], b)
    span = hi - lo
    return (lo[0] - pad * span[0], hi[0] + pad * span[0]), (lo[1] - pad * span[1], hi[1] + pad * span[1])


def draw_particles(ax, xy, r, **kw):
    """Disks of radii r (m) at xy (N, 2), to scale (data units); returns the collection."""
    from matplotlib.collections import EllipseCollection

    kw = {"linewidths": 0.2, "edgecolors": "0.3", **kw}
    coll = EllipseCollection(widths=2 * r, heights=2 * r, angles=np.zeros_like(r), units="xy", offsets=xy,
                             offset_transform=ax.transData, **kw)
    ax.add_collection(coll)
    return coll


def draw_walls(ax, scene, xlim, ylim):
    """The scene's walls as black lines across the view."""
    walls = scene.walls
    for pos in (walls.left, walls.right):
        if pos is not None:
            ax.plot([pos, pos], ylim, color="k", lw=1.5)
    for pos in (walls.bottom, walls.top):
        if pos is not None:
            ax.plot(xlim, [pos, pos], color="k", lw=1.5)


@contextlib.contextmanager
def _atomic_path(path):
    """A temporary path next to ``path`` (same suffix) moved onto it on success."""
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=directory, prefix="." + os.path.basename(path) + ".",
                               suffix=os.path.splitext(path)[1])
    os.close(fd)
    mask = os.umask(0)   # the process's umask (read by setting it, then restored)
    os.umask(mask)
    os.chmod(tmp, 0o666 & ~mask)   # mkstemp makes 0600; give the movie the usual mode
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def animate(scene, records, path=None, color_by="speed", *, frames=None, fps: float = 10.0, dpi: int = 100,
            figsize=None, cmap=None, vmin=None, vmax=None):
    """A movie of the recorded frames: the disks to scale, the walls, a time label.

    path: None: an inline HTML animation (``IPython.display.HTML`` if IPython
      is installed, else the HTML string), for notebooks.  Else the file to
      write (atomically; the directory is created): ``.mp4`` (needs ffmpeg,
      ``ffmpeg_path``), ``.gif`` (Pillow, always available with matplotlib),
      or no suffix: ``.mp4`` if ffmpeg is found, else ``.gif``, appended.
    color_by: "speed" (|v|), "spin" (black clockwise, white counter-clockwise),
      "impacts" (impacts per ms in the interval ending at each frame, needs
      record "impacts"), an (N,) or (frames, N) array, or None.
    frames: indices of the recorded frames to show (default: all).
    fps: frames per second of the movie.

    Returns the path written, or the HTML animation.
    """
    from matplotlib import animation
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from .plotting import colour_values

    x = need(records, "x").astype(float)
    t = need(records, "t").astype(float)
    r = np.asarray(scene.radius, float) * np.ones(x.shape[1])
    idx = np.arange(len(t)) if frames is None else np.asarray(frames, int).reshape(-1)
    if idx.size == 0 or idx.min() < -len(t) or idx.max() >= len(t):
        raise ValueError(f"frames must be indices into the {len(t)} recorded frames, got {frames!r}")
    if not (isinstance(fps, (int, float)) and fps > 0):
        raise ValueError(f"fps must be a number > 0, got {fps!r}")
    path, writer, rc = _writer(path, fps, animation)

    values, default_cmap, lims, label = colour_values(records, color_by, x.shape[1])
    xlim, ylim = frame_limits(scene, x[idx], r)
    aspect = (ylim[1] - ylim[0]) / (xlim[1] - xlim[0])
    fig = Figure(figsize=figsize or (min(8.0, max(3.0, 6.0 / aspect)), min(8.0, max(3.0, 6.0 * aspect)) + 0.6),
                 layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    draw_walls(ax, scene, xlim, ylim)
    kw = {"facecolors": "tab:orange"} if values is None else {"cmap": cmap or default_cmap}
    disks = draw_particles(ax, x[idx[0]], r, **kw)
    if values is not None:
        disks.set_clim(lims[0] if vmin is None else vmin, lims[1] if vmax is None else vmax)
        if label:
            fig.colorbar(disks, ax=ax, label=label, shrink=0.7)
    label_t = ax.set_title("")

    def show(k):
        disks.set_offsets(x[k])
        if values is not None:
            disks.set_array(np.asarray(values[k] if values.ndim == 2 else values, float))
        label_t.set_text(f"t = {t[k] * 1e3:.2f} ms")
        return disks, label_t

    anim = animation.FuncAnimation(fig, show, frames=list(idx), interval=1000.0 / fps, blit=False,
                                   repeat=False)
    if path is None:
        html = anim.to_jshtml(fps=fps)
        try:
            from IPython.display import HTML
        except ImportError:
            return html
        return HTML(html)
    import matplotlib

    with _atomic_path(path) as tmp, matplotlib.rc_context(rc):
        anim.save(tmp, writer=writer, dpi=dpi)
    return path


def _writer(path, fps, animation):
    """(path with its suffix, matplotlib writer, rcParams to save under) for ``animate``."""
    if path is None:
        return None, None, {}
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"path must be None or a file path, got {type(path).__name__}")
    path = os.fspath(path)
    suffix = os.path.splitext(path)[1].lower()
    exe = ffmpeg_path()
    if suffix == "":
        suffix = ".mp4" if exe else ".gif"
        path += suffix
    if suffix == ".gif":
        return path, animation.PillowWriter(fps=fps), {}
    if suffix == ".mp4":
        if exe is None:
            raise ValueError(f"{path}: writing MP4 needs ffmpeg (on PATH, or pip install imageio-ffmpeg); "
                             "write a .gif instead")
        # codec h264: matplotlib then rounds the frame to even pixel sizes and asks for yuv420p
        return path, animation.FFMpegWriter(fps=fps, codec="h264"), {"animation.ffmpeg_path": exe}
    raise ValueError(f"{path}: the movie's suffix must be .mp4 or .gif (or none: chosen), got {suffix!r}")
