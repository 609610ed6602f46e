"""A 3D replay of a run, rendered offscreen (no display needed).

``dualarm-hil render RUN [--out FILE.mp4|.gif] [--fps N] [--every K]`` poses the
robot of the run (its URDF with the run's payloads, in a PyBullet ``DIRECT`` client) at
the telemetry's true joint angles every K ticks, renders it with PyBullet's software
renderer (``getCameraImage`` with ``ER_TINY_RENDERER``), draws the hands' reference path
(the forward kinematics of the reference angles: the B of the ``b-shape`` scenario) and
their attained trail, the payloads as spheres, and captions with time, tick, target
state, active faults and the safe state; encoded with imageio (GIF through Pillow,
MP4 through imageio-ffmpeg).
"""

from __future__ import annotations

import json
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import click
import numpy as np
from numpy.typing import NDArray
from PIL import Image, ImageDraw, ImageFont

from dualarm_hil.host import kinematics
from dualarm_hil.host.telemetry import Telemetry
from dualarm_hil.paper.parameters import JOINTS_PER_ARM
from dualarm_hil.protocol.codec import TargetState

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on 3.10 only
    import tomli as tomllib

Matrix = NDArray[np.float64]
FORMATS = (".gif", ".mp4")
REFERENCE_RGB = (30, 30, 30)
TRAIL_RGB = ((31, 119, 180), (214, 39, 40))  # left, right hand
FAULT_RGB, SAFE_RGB, OK_RGB = (230, 120, 0), (200, 0, 0), (0, 120, 0)
PAYLOAD_RGB = (217, 166, 26)
PATH_STEP_TICKS = 5  # reference path sampled every this many ticks


@dataclass(frozen=True)
class Camera:
    """Where the replay is seen from (world frame, m and degrees) and the image size."""

    width_px: int = 480
    height_px: int = 360
    target_m: tuple[float, float, float] = (0.2, 0.0, 1.02)
    distance_m: float = 1.65
    yaw_deg: float = 60.0
    pitch_deg: float = -20.0
    fov_deg: float = 45.0

    def matrices(self, p: Any) -> tuple[list[float], list[float]]:
        view = p.computeViewMatrixFromYawPitchRoll(
            cameraTargetPosition=list(self.target_m), distance=self.distance_m,
            yaw=self.yaw_deg, pitch=self.pitch_deg, roll=0.0, upAxisIndex=2)
        projection = p.computeProjectionMatrixFOV(
            fov=self.fov_deg, aspect=self.width_px / self.height_px, nearVal=0.05, farVal=5.0)
        return list(view), list(projection)

    def project(self, view: Sequence[float], projection: Sequence[float],
                points_m: Matrix) -> Matrix:
        """Pixel coordinates (n × 2) of world points (n × 3)."""
        v = np.asarray(view, dtype=float).reshape(4, 4, order="F")
        pr = np.asarray(projection, dtype=float).reshape(4, 4, order="F")
        homogeneous = np.column_stack([points_m, np.ones(len(points_m))])
        clip = homogeneous @ (pr @ v).T
        ndc = clip[:, :3] / clip[:, 3:4]
        return np.column_stack([(ndc[:, 0] + 1) / 2 * self.width_px,
                                (1 - ndc[:, 1]) / 2 * self.height_px])


@dataclass
class Replay:
    """A run read back for rendering."""

    telemetry: Telemetry
    summary: dict[str, Any]
    config: dict[str, Any]
    title: str

    @classmethod
    def read(cls, run_dir: Path) -> Replay:
        from dualarm_hil.host.plots import run_title

        summary = json.loads((run_dir / "summary.json").read_text())
        config = tomllib.loads((run_dir / "config.toml").read_text())
        return cls(Telemetry(run_dir / "telemetry.csv"), summary, config,
                   run_title(summary, run_dir.name))

    @property
    def payload_kg(self) -> tuple[float, float]:
        values = self.config.get("payload_kg", [0.0, 0.0])
        return float(values[0]), float(values[1])

    def hand_paths_m(self, column: str) -> list[Matrix]:
        """Per arm, the hand position (ticks/PATH_STEP_TICKS × 3) of joint column ``column``."""
        q = self.telemetry.joints(column)[::PATH_STEP_TICKS]
        return [np.array([kinematics.end_effector_position_m(
            row[arm * JOINTS_PER_ARM:(arm + 1) * JOINTS_PER_ARM], arm) for row in q])
            for arm in range(2)]

    def captions(self, row: int) -> list[tuple[str, tuple[int, int, int]]]:
        """Caption lines of the frame at telemetry row ``row``, with their colours."""
        t_s = float(self.telemetry.column("t_s")[row])
        tick = int(self.telemetry.column("tick")[row])
        state = int(self.telemetry.column("target_state")[row])
        name = TargetState(state).name if state in {s.value for s in TargetState} else "?"
        lines = [(f"{self.title}   t = {t_s:5.2f} s   tick {tick}   target {name}", OK_RGB)]
        active = active_faults(self.summary.get("fault_events") or [], t_s)
        if active:
            lines.append(("FAULT: " + ", ".join(active), FAULT_RGB))
        if self.telemetry.column("safe")[row] > 0.5:
            lines.append(("SAFE STATE: drives off, brakes on", SAFE_RGB))
        return lines


def active_faults(events: Sequence[dict[str, Any]], t_s: float) -> list[str]:
    """The faults whose window contains ``t_s`` (from the summary's start/end events)."""
    active: dict[str, bool] = {}
    for event in sorted(events, key=lambda e: float(e.get("t_s", 0.0))):
        if float(event.get("t_s", 0.0)) > t_s:
            break
        name = str(event.get("fault", "?"))
        if event.get("event") == "start":
            active[name] = True
        elif event.get("event") == "end":
            active.pop(name, None)
    return list(active)


class Scene:
    """The robot of a run in a PyBullet DIRECT client, posed frame by frame."""

    def __init__(self, replay: Replay, camera: Camera) -> None:
        from dualarm_hil.host.plant import RobotModel
        from dualarm_hil.host.quiet_pybullet import pybullet

        self.p = pybullet
        self.camera = camera
        self.model = RobotModel(payload_kg=replay.payload_kg, gravity=False)
        client = self.model.client_id
        self.payloads = [self._sphere(mass_kg, client) for mass_kg in replay.payload_kg]
        self.view, self.projection = camera.matrices(self.p)

    def _sphere(self, mass_kg: float, client: int) -> int:
        radius_m = 0.025 + 0.012 * mass_kg ** (1 / 3) if mass_kg > 0 else 0.0
        if radius_m == 0.0:
            return -1
        shape = self.p.createVisualShape(self.p.GEOM_SPHERE, radius=radius_m,
                                         rgbaColor=[c / 255 for c in PAYLOAD_RGB] + [1.0],
                                         physicsClientId=client)
        return int(self.p.createMultiBody(baseMass=0, baseVisualShapeIndex=shape,
                                          physicsClientId=client))

    def pose(self, q_rad: Matrix) -> None:
        p, body, client = self.p, self.model.body_id, self.model.client_id
        for joint, q in zip(self.model.joint_indices, q_rad, strict=True):
            p.resetJointState(body, joint, float(q), 0.0, physicsClientId=client)
        for sphere, link in zip(self.payloads, self.model.payload_link_indices, strict=True):
            if sphere >= 0:
                position = p.getLinkState(body, link, computeForwardKinematics=True,
                                          physicsClientId=client)[4]
                p.resetBasePositionAndOrientation(sphere, position, [0, 0, 0, 1],
                                                  physicsClientId=client)

    def image(self) -> Image.Image:
        camera = self.camera
        _, _, rgba, _, _ = self.p.getCameraImage(
            camera.width_px, camera.height_px, viewMatrix=self.view,
            projectionMatrix=self.projection, renderer=self.p.ER_TINY_RENDERER,
            physicsClientId=self.model.client_id)
        pixels = np.asarray(rgba, dtype=np.uint8).reshape(camera.height_px, camera.width_px, 4)
        return Image.fromarray(pixels[:, :, :3])

    def close(self) -> None:
        self.model.close()


def frames(replay: Replay, every: int, camera: Camera) -> Iterator[NDArray[np.uint8]]:
    """The replay's frames (H × W × 3), one every ``every`` ticks and the last one."""
    rows = list(range(0, len(replay.telemetry), every))
    if rows and rows[-1] != len(replay.telemetry) - 1:
        rows.append(len(replay.telemetry) - 1)
    reference = replay.hand_paths_m("q_r")
    attained = replay.hand_paths_m("q")
    q = replay.telemetry.joints("q")
    font = _font()
    scene = Scene(replay, camera)
    try:
        ref_px = [camera.project(scene.view, scene.projection, path) for path in reference]
        trail_px = [camera.project(scene.view, scene.projection, path) for path in attained]
        for row in rows:
            scene.pose(q[row])
            image = scene.image()
            draw = ImageDraw.Draw(image)
            upto = row // PATH_STEP_TICKS + 1
            for arm in range(2):
                draw.line([tuple(xy) for xy in ref_px[arm]], fill=REFERENCE_RGB, width=1)
                if upto > 1:
                    draw.line([tuple(xy) for xy in trail_px[arm][:upto]], fill=TRAIL_RGB[arm],
                              width=2)
            _captions(draw, replay.captions(row), font)
            yield np.asarray(image)
    finally:
        scene.close()


def _font() -> Any:
    try:
        return ImageFont.load_default(size=13)
    except TypeError:  # Pillow < 10.1: the bitmap font has one size
        return ImageFont.load_default()


def _captions(draw: ImageDraw.ImageDraw, lines: Sequence[tuple[str, tuple[int, int, int]]],
              font: Any) -> None:
    y = 4
    for text, colour in lines:
        draw.text((6, y), text, fill=colour, font=font)
        y += 16
    y = draw.im.size[1] - 18
    x = 6
    for text, colour in (("reference path", REFERENCE_RGB), ("left hand", TRAIL_RGB[0]),
                         ("right hand", TRAIL_RGB[1]), ("payload", PAYLOAD_RGB)):
        draw.line([(x, y + 8), (x + 16, y + 8)], fill=colour, width=3)
        draw.text((x + 20, y), text, fill=REFERENCE_RGB, font=font)
        x += 28 + int(draw.textlength(text, font=font))


def write_video(images: Iterator[NDArray[np.uint8]], path: Path, fps: float) -> int:
    """Encode frames to GIF (Pillow) or MP4 (imageio-ffmpeg); the number of frames."""
    import imageio.v2 as imageio

    count = 0
    if path.suffix.lower() == ".gif":
        writer = imageio.get_writer(path, mode="I", duration=1000.0 / fps, loop=0)
    else:
        writer = imageio.get_writer(path, fps=fps, codec="libx264", quality=6,
                                    macro_block_size=8, ffmpeg_log_level="error")
    with writer:
        for image in images:
            writer.append_data(image)
            count += 1
    return count


def render_run(run_dir: Path, out: Path, fps: float = 20.0, every: int | None = None,
               camera: Camera | None = None) -> int:
    """Render a run to ``out`` (.gif or .mp4); the number of frames written."""
    replay = Replay.read(run_dir)
    if len(replay.telemetry) == 0:
        raise click.UsageError(f"{run_dir}: the run has no ticks to render")
    t_s = replay.telemetry.column("t_s")
    period_s = float(t_s[1] - t_s[0]) if len(t_s) > 1 else 1e-3
    step = every or max(1, round(1.0 / (fps * period_s)))  # default: real time
    return write_video(frames(replay, step, camera or Camera()), out, fps)


@click.command("render")
@click.argument("run_dir", type=click.Path(path_type=Path, exists=True, file_okay=False))
@click.option("--out", type=click.Path(path_type=Path, dir_okay=False),
              help="Video to write, .gif or .mp4 (default: RUN_DIR/replay.gif).")
@click.option("--fps", type=click.FloatRange(1, 60), default=20.0, show_default=True,
              help="Frames per second of the video.")
@click.option("--every", type=click.IntRange(min=1),
              help="One frame every K ticks (default: real time at --fps).")
@click.option("--size", type=(click.IntRange(64, 1920), click.IntRange(64, 1080)),
              default=(480, 360), show_default=True, help="Width and height in pixels.")
def render(run_dir: Path, out: Path | None, fps: float, every: int | None,
           size: tuple[int, int]) -> None:
    """Render a run as a 3D replay (offscreen, PyBullet's software renderer)."""
    for name in ("telemetry.csv", "summary.json", "config.toml"):
        if not (run_dir / name).is_file():
            raise click.BadParameter(f"{run_dir} has no {name}", param_hint="RUN_DIR")
    path = out or run_dir / "replay.gif"
    if path.suffix.lower() not in FORMATS:
        raise click.BadParameter(f"{path.name}: the suffix must be one of {', '.join(FORMATS)}",
                                 param_hint="--out")
    count = render_run(run_dir, path, fps, every, Camera(width_px=size[0], height_px=size[1]))
    click.echo(f"{path}: {count} frames at {fps:g} fps")
