"""Render each rerun recording of a run to a PNG, headless, as the native viewer opens it.

    python scripts/screenshot_recordings.py runs/default --out docs/recordings

Finds train.rrd, eval/poses.rrd, grasp/grasp.rrd, reach_map/reach_map.rrd,
place/place.rrd and path/path.rrd under the run (whichever exist) and writes ``<out>/<name>.png``. Without a
display it starts ``Xvfb :99`` and renders with Mesa's CPU Vulkan driver (Debian:
``apt-get install xvfb mesa-vulkan-drivers``). Prints each file's size beside its PNG.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RECORDINGS = (
    "train.rrd",
    "eval/poses.rrd",
    "grasp/grasp.rrd",
    "reach_map/reach_map.rrd",
    "place/place.rrd",
    "path/path.rrd",
)
LAVAPIPE = "/usr/share/vulkan/icd.d/lvp_icd.x86_64.json"


def _viewer() -> str:
    exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    if not Path(exe).exists():
        sys.exit("error: the rerun viewer is not installed (pip install rerun-sdk)")
    return exe


def _headless_env() -> tuple[dict, subprocess.Popen | None]:
    """The environment to run the viewer in, and the Xvfb we started (or None)."""
    env = dict(os.environ)
    env.setdefault("XDG_RUNTIME_DIR", tempfile.mkdtemp(prefix="xdg-"))
    if Path(LAVAPIPE).exists():
        env.setdefault("VK_ICD_FILENAMES", LAVAPIPE)
    if env.get("DISPLAY"):
        return env, None
    if shutil.which("Xvfb") is None:
        sys.exit("error: no display and no Xvfb (apt-get install xvfb mesa-vulkan-drivers)")
    xvfb = subprocess.Popen(
        ["Xvfb", ":99", "-screen", "0", "1400x900x24"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    time.sleep(1.0)
    env["DISPLAY"] = ":99"
    return env, xvfb


def screenshot(
    rrd: Path, png: Path, env: dict, size: str = "1400x900", timeout: float = 180
) -> None:
    """Open ``rrd`` in the viewer and save what its window shows as ``png``."""
    cmd = [_viewer(), str(rrd), "--window-size", size, "--screenshot-to", str(png)]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
    if done.returncode != 0 or not png.exists():
        tail = (done.stderr or done.stdout).strip().splitlines()[-1:] or ["no output"]
        raise RuntimeError(f"{rrd}: the viewer failed (rc {done.returncode}): {tail[0]}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="a run directory (runs/default)")
    ap.add_argument("--out", type=Path, default=Path("docs/recordings"))
    ap.add_argument("--size", default="1400x900", help="window size WxH")
    a = ap.parse_args()
    found = [a.run / r for r in RECORDINGS if (a.run / r).is_file()]
    if not found:
        sys.exit(f"error: {a.run}: no recordings ({', '.join(RECORDINGS)})")
    a.out.mkdir(parents=True, exist_ok=True)
    env, xvfb = _headless_env()
    try:
        for rrd in found:
            png = a.out / f"{rrd.stem}.png"
            t = time.perf_counter()
            screenshot(rrd, png, env, a.size)
            print(
                f"{rrd}: {rrd.stat().st_size / 1e6:.2f} MB -> {png} ({time.perf_counter() - t:.0f} s)"
            )
    finally:
        if xvfb is not None:
            xvfb.terminate()


if __name__ == "__main__":
    main()
