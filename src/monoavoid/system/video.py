"""Write frames to MP4 (imageio-ffmpeg) or GIF, atomically."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np


def write_video(frames: Sequence[np.ndarray], path: str | Path, fps: int = 10) -> Path:
    """Frames (H, W, 3) uint8 -> `path` (.mp4 or .gif); written to a temp file, then renamed."""
    import imageio.v3 as iio

    path = Path(path)
    if path.suffix not in (".mp4", ".gif"):
        raise ValueError(f"video path must end in .mp4 or .gif, got {path.name!r}")
    if len(frames) == 0:  # not `not frames`: an array of frames has no truth value
        raise ValueError("no frames to write")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp" + path.suffix)
    stack = np.stack(frames)
    if path.suffix == ".mp4":
        _write_mp4(stack, tmp, fps)
    else:
        iio.imwrite(tmp, stack, duration=1000 / fps, loop=0)
    tmp.replace(path)
    return path


def _write_mp4(stack: np.ndarray, path: Path, fps: int) -> None:
    import imageio.v2 as imageio

    # yuv420p plays everywhere; frame sides are multiples of 16, so ffmpeg does not resize.
    with imageio.get_writer(path, fps=fps, codec="libx264", macro_block_size=16, pixelformat="yuv420p",
                            ffmpeg_log_level="error") as writer:
        for frame in stack:
            # imageio before 2.39 types v2's get_writer as returning the v3 base class (no append_data);
            # later releases type it right, so the ignore must also tolerate being unused
            writer.append_data(frame)  # type: ignore[attr-defined, unused-ignore]
