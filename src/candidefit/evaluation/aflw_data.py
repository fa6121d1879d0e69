"""The AFLW2000-3D head-pose data (Zhu et al., CVPR 2016): :func:`read_aflw`, :func:`protocol_faces`
and AFLW's rotation ``R = Rx(pitch)·Ry(yaw)·Rz(roll)``, which every estimate is converted to
(:func:`aflw_rotation_from_camera`; signs: docs/research/evaluation.md, "AFLW2000-3D")."""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from candidefit.errors import InputError
from candidefit.evaluation.datafile import SkippedRow, good_rows, number, point_outside, skip_row
from candidefit.model.frame import R_HEAD

__all__ = [
    "AFLW_SETS",
    "LANDMARK_FILES",
    "POSE_FILE",
    "AflwPose",
    "AflwFace",
    "AflwData",
    "default_aflw_dir",
    "aflw_rotation",
    "aflw_angles",
    "aflw_rotation_from_camera",
    "camera_rotation_from_opengl",
    "aflw_pose_of_result",
    "geodesic_deg",
    "angle_error_deg",
    "read_aflw",
    "protocol_faces",
]

#: The landmark sets and their files.
LANDMARK_FILES = {"pt3d68": "landmarks_pt3d68.csv", "reannotated": "landmarks_reannotated68.csv"}
AFLW_SETS = tuple(LANDMARK_FILES)
POSE_FILE = "pose_gt.csv"
_N_POINTS = 68
_COORDS = tuple(f"{a}{k}" for k in range(_N_POINTS) for a in ("x", "y"))
_POSE_COLUMNS = ("id", "index", "yaw_deg", "pitch_deg", "roll_deg", "source", "in_eval_range_99")
#: How far (times the image's width and height) beyond the image a landmark may lie before its row is
#: skipped (``pt3d_68``'s model points of a face at the crop's edge lie outside it).
_OUTSIDE_MARGIN = 1.0
_FLIP_YZ = np.diag([1.0, -1.0, -1.0])
_FLIP_YZ.setflags(write=False)


def default_aflw_dir() -> Path:
    """``../shared/aflw2000`` beside the repository checkout."""
    from candidefit.util.paths import shared_dir

    return shared_dir() / "aflw2000"


# --- The convention --------------------------------------------------------------------------------

def aflw_rotation(yaw, pitch, roll) -> np.ndarray:
    """AFLW's ``R = Rx(pitch)·Ry(yaw)·Rz(roll)`` (Zhu's matrices) of angles in degrees."""
    return Rotation.from_euler("ZYX", [roll, yaw, pitch], degrees=True).as_matrix().T


def aflw_angles(R) -> tuple[float, float, float]:
    """``(yaw, pitch, roll)`` in degrees of an AFLW rotation (inverse of :func:`aflw_rotation`;
    yaw in [−90, 90], pitch and roll in (−180, 180])."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # gimbal lock at |yaw| = 90: roll set to 0
        roll, yaw, pitch = Rotation.from_matrix(np.asarray(R, float).T).as_euler("ZYX", degrees=True)
    return float(yaw), float(pitch), float(roll)


def aflw_rotation_from_camera(R_cam) -> np.ndarray:
    """AFLW's rotation ``diag(1, −1, −1) · R_cam`` of a rotation from the model (x to the viewer's right,
    y up, z toward the viewer) to OpenCV camera coordinates; every estimate passes through it."""
    return _FLIP_YZ @ np.asarray(R_cam, float)


def camera_rotation_from_opengl(R_gl) -> np.ndarray:
    """The OpenCV camera rotation of a rotation into OpenGL view coordinates (x right, y up, z
    toward the viewer; eos's ``RenderingParameters``)."""
    return _FLIP_YZ @ np.asarray(R_gl, float)


def aflw_pose_of_result(result) -> np.ndarray | None:
    """AFLW's rotation of a candidefit fit's head pose (``result.pose``), None without one:
    the head frame's rotation (the camera's ``rotation`` @ :data:`~candidefit.model.frame.R_HEAD`,
    what the reported yaw/pitch/roll describe) through :func:`aflw_rotation_from_camera`."""
    if result.pose is None:
        return None
    return aflw_rotation_from_camera(np.asarray(result.pose.camera.R, float) @ R_HEAD)


def geodesic_deg(Ra, Rb) -> float:
    """The angle (degrees) of the rotation between ``Ra`` and ``Rb``."""
    c = (np.trace(np.asarray(Ra, float).T @ np.asarray(Rb, float)) - 1.0) / 2.0
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


def angle_error_deg(estimate, truth):
    """``estimate − truth`` in degrees, wrapped to [−180, 180)."""
    return (np.asarray(estimate, float) - np.asarray(truth, float) + 180.0) % 360.0 - 180.0


# --- Reading ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class AflwPose:
    """A row of ``pose_gt.csv``: the ground truth in AFLW's convention (degrees)."""

    id: str
    index: int
    yaw: float
    pitch: float
    roll: float
    source: str
    in_range: bool
    line: int

    @property
    def rotation(self) -> np.ndarray:
        return aflw_rotation(self.yaw, self.pitch, self.roll)


@dataclass(frozen=True, eq=False)
class AflwFace:
    """A face with its pose and its landmarks (68, 2; 0-based pixel centres) per set."""

    pose: AflwPose
    landmarks: dict[str, np.ndarray] = field(repr=False)
    image_size: tuple[int, int]

    @property
    def id(self) -> str:
        return self.pose.id


@dataclass(frozen=True, eq=False)
class AflwData:
    """What :func:`read_aflw` read: the faces in every set asked for (by ``index``), the rows
    skipped, and the number of rows per file."""

    faces: tuple[AflwFace, ...]
    skipped: tuple[SkippedRow, ...]
    rows: dict[str, int]


def _pose_row(cells, col, line) -> AflwPose:
    index = number(cells, col, "index")
    flag = number(cells, col, "in_eval_range_99")
    if index != int(index) or flag not in (0.0, 1.0):
        raise ValueError("index must be a whole number and in_eval_range_99 0 or 1")
    yaw, pitch, roll = (number(cells, col, f"{a}_deg") for a in ("yaw", "pitch", "roll"))
    return AflwPose(cells[col["id"]].strip(), int(index), yaw, pitch, roll, cells[col["source"]].strip(), flag == 1.0,
                    line)


def _landmark_row(cells, col, line) -> tuple[np.ndarray, tuple[int, int], int]:
    w, h = number(cells, col, "width"), number(cells, col, "height")
    if not (w == int(w) and h == int(h) and w >= 1 and h >= 1):
        raise ValueError(f"image size {w:g} x {h:g} is not whole positive pixels")
    pts = np.array([number(cells, col, c) for c in _COORDS]).reshape(_N_POINTS, 2) - 1.0  # 1-based
    why = point_outside(pts, (int(w), int(h)), _OUTSIDE_MARGIN, one_based=True)
    if why:
        raise ValueError(why)
    return pts, (int(w), int(h)), line


def read_aflw(folder=None, sets: Sequence[str] = AFLW_SETS, warn: Callable[[str], None] | None = None) -> AflwData:
    """The faces of ``folder`` in the pose file and every set's landmark file, by ``index``; ``warn`` gets
    one line per skipped row; InputError naming the folder or file (and line) when there is no face."""
    folder = Path(folder) if folder is not None else default_aflw_dir()
    warn = warn if warn is not None else (lambda msg: warnings.warn(msg, stacklevel=3))
    if not folder.is_dir():
        raise InputError("aflw: not a directory", folder, param="aflw")
    skipped: list[SkippedRow] = []
    poses, n_pose = good_rows(folder / POSE_FILE, _POSE_COLUMNS, "AFLW pose", "id", _pose_row, skipped, warn)
    rows = {POSE_FILE: n_pose}
    marks = {}
    for s in sets:
        path = folder / LANDMARK_FILES[s]
        marks[s], rows[LANDMARK_FILES[s]] = good_rows(path, ("id", "width", "height") + _COORDS, "AFLW landmark",
                                                      "id", _landmark_row, skipped, warn)
    faces = _joined(folder, poses, marks, skipped, warn)
    if not faces:
        raise InputError("no usable face in the AFLW folder", folder)
    return AflwData(tuple(faces), tuple(skipped), rows)


def _joined(folder: Path, poses: dict, marks: dict, skipped: list, warn: Callable[[str], None]) -> list[AflwFace]:
    """The faces with a pose row and a landmark row of the same image size in every set of
    ``marks``, by ``index``; a row without the others, or of another size, is skipped, once per face."""
    counted = {r.name for r in skipped}  # a face a bad row of one file left out: counted once
    first = next(iter(marks))  # the image size is the first set's (the same in every set)
    faces = []
    for pid, pose in sorted(poses.items(), key=lambda kv: kv[1].index):
        lacking = [s for s in marks if pid not in marks[s]]
        sizes = sorted({marks[s][pid][1] for s in marks if pid in marks[s]})
        if lacking or len(sizes) > 1:
            if pid not in counted:
                why = ("an empty id" if not pid else f"no landmarks in {LANDMARK_FILES[lacking[0]]}" if lacking
                       else "its landmark files give other image sizes: " + ", ".join(f"{w} x {h}" for w, h in sizes))
                skip_row(skipped, warn, folder / POSE_FILE, pose.line, pid, why)
                counted.add(pid)
            continue
        faces.append(AflwFace(pose, {s: marks[s][pid][0] for s in marks}, marks[first][pid][1]))
    for s, rows in marks.items():  # a landmark row of no pose row
        for pid, (_, _, line) in rows.items():
            if pid not in poses and pid not in counted:
                skip_row(skipped, warn, folder / LANDMARK_FILES[s], line, pid, f"no pose in {POSE_FILE}")
                counted.add(pid)
    return faces


def protocol_faces(faces: Sequence[AflwFace], n: int | None = None) -> list[AflwFace]:
    """The evaluated faces: ``in_eval_range_99 == 1``, not a ``fit_all3`` row (an unusual Euler
    triple), the first ``n`` by ``index`` when given."""
    out = [f for f in faces if f.pose.in_range and not f.pose.source.startswith("fit_all3")]
    return out if n is None else out[:n]
