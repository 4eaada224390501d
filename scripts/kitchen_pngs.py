"""Write docs/franka_kitchen_<camera>_{start,end}.png: the first and last frame of an expert episode.

Usage (from the repository root)::

    MUJOCO_GL=egl .venv/bin/python scripts/kitchen_pngs.py [--out docs] [--size 256]

``left_cap2`` is shown on a ``knob1_on`` episode (it looks at knob 1), ``right_cap2`` on a
``sdoor_open`` episode (the microwave and the slide cabinet from above). The episode is the
first demo seed on which the expert succeeds. PNGs are written with zlib only (no imaging
library needed).
"""

from __future__ import annotations

import argparse
import os
import struct
import zlib
from pathlib import Path

import numpy as np

VIEWS = {"left_cap2": "knob1_on", "right_cap2": "sdoor_open"}
"""camera -> the task whose expert episode it shows."""


def write_png(path: Path, image: np.ndarray) -> None:
    """Write an ``uint8 [H, W, 3]`` image as an 8-bit RGB PNG."""
    image = np.ascontiguousarray(image, dtype=np.uint8)
    h, w, c = image.shape
    if c != 3:
        raise ValueError(f"expected an RGB image, got {c} channels")
    raw = b"".join(b"\x00" + image[row].tobytes() for row in range(h))

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    png = (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
           + chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b""))
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_bytes(png)
    tmp.replace(path)


def expert_episode_frames(task: str, camera: str, size: int = 256, backend: str = "egl",
                          max_tries: int = 20) -> tuple[np.ndarray, np.ndarray, int]:
    """First and last frame from ``camera`` of the first successful expert episode of ``task``.

    Returns:
        ``(start, end, seed)``.
    """
    from evalkit.demos import DEMO_SEED_BASE
    from evalkit.envs import make_suite
    from evalkit.render import RenderSettings

    suite = make_suite("franka_kitchen")
    env = suite.make_env(task, RenderSettings(width=size, height=size, backend=backend))
    try:
        for i in range(max_tries):
            seed = DEMO_SEED_BASE + i
            env.reset(seed)
            expert = suite.make_expert(task)
            expert.reset(env)
            start = env.render(camera)
            steps = [env.step(expert.act(env)) for _ in range(suite.task_spec(task).horizon)]
            if suite.episode_metrics(steps, task=task)["success"] > 0:
                return start, env.render(camera), seed
        raise RuntimeError(f"the {task} expert did not succeed in {max_tries} episodes")
    finally:
        env.close()


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("docs"))
    ap.add_argument("--size", type=int, default=256)
    args = ap.parse_args(argv)
    backend = os.environ.get("MUJOCO_GL", "egl")
    args.out.mkdir(parents=True, exist_ok=True)
    for camera, task in VIEWS.items():
        start, end, seed = expert_episode_frames(task, camera, args.size, backend)
        for name, frame in (("start", start), ("end", end)):
            path = args.out / f"franka_kitchen_{camera}_{name}.png"
            write_png(path, frame)
            print(f"{path}: {task} expert episode, seed {seed}, {name}")


if __name__ == "__main__":
    main()
