"""The 3D scene of a recording: the plant's static shapes and, per scene
tick, the stage, tips, hinges and the construction points of Fig. 2-4 (in mm,
world frame {W}, z up), drawn from what the plant says of itself
(``Plant.scene``, ``Plant.hinge_points``), never from a model file of its own.

The moving parts are buffered (``SceneColumns.add``, one row per scene tick)
and sent as columns (``SceneColumns.send``: one ``send_columns`` per entity);
what never changes (labels, colours, radii, half sizes, fill mode) is logged
once, static (``log_static_scene``)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..geometry import Pose, points_of_pose
from ..params import StageGeometry
from ..plant.base import SceneGeom
from ..units import PER_M_MM as MM

__all__ = ["ScalarColumns", "SceneColumns", "log_static_scene", "time_columns"]

BODY_PATHS = {"world": "scene", "stage": "scene/stage"}
"""Where a shape of each body is drawn (scene/stage carries the stage's transform)."""

DRAW_Z = 0.012
"""Height at which the construction points are drawn above the hardware [m]."""

CIRCLE_SEGMENTS = 96
"""The circle of diameter PQ as a closed strip of this many segments."""
_ANGLES = np.linspace(0.0, 2 * np.pi, CIRCLE_SEGMENTS + 1)
_COS, _SIN = np.cos(_ANGLES), np.sin(_ANGLES)
_Z_AXIS = (0.0, 0.0, 1.0)

POINTS: dict[str, dict[str, Any]] = {
    "scene/tips": {"labels": ["P", "Q"], "radii": 0.8, "colors": [(230, 120, 20)]},
    "scene/hinges": {"labels": ["hinge P", "hinge Q"], "radii": 0.6, "colors": [(220, 30, 30)]},
    "scene/cor_A": {"labels": ["A (CoR)"], "radii": 1.0, "colors": [(250, 0, 200)]},
    "scene/T": {"labels": ["T"], "radii": 0.8, "colors": [(0, 160, 160)]},
    "scene/points": {"labels": ["O", "M", "S", "C"], "radii": 0.5, "colors": [(40, 40, 40)]},
}
"""The static style of each moving point set (Points3D)."""
STRIPS: dict[str, dict[str, Any]] = {
    "scene/circle_pq": {"colors": [(250, 0, 200)], "radii": 0.15},
    "scene/pq": {"colors": [(230, 120, 20)], "radii": 0.2},
}
"""The static style of each moving line strip (LineStrips3D)."""
BOXES: dict[str, dict[str, Any]] = {
    "scene/pzt1": {"half_sizes": [[12, 6, 3]], "colors": [(51, 89, 178)], "labels": ["PZT1"]},
    "scene/pzt2": {"half_sizes": [[6, 12, 3]], "colors": [(51, 89, 178)], "labels": ["PZT2"]},
    "scene/carriages": {"half_sizes": [[5, 4, 2], [4, 5, 2]], "colors": [(217, 140, 38)]},
}
"""The static size and style of each moving box set (Boxes3D, solid) [mm]."""


def time_columns(ticks: Any, times: Any) -> list[Any]:
    """The ``tick`` and ``sim_time`` index columns of rows at control ticks
    ``ticks`` and simulated times ``times`` [s]. The times are rounded to whole
    nanoseconds as ``set_time`` rounds them (a float array given to
    ``rr.TimeColumn`` would be truncated instead)."""
    import rerun as rr

    ns = np.round(np.asarray(times, np.float64) * 1e9).astype(np.int64)
    return [
        rr.TimeColumn("tick", sequence=np.asarray(ticks, np.int64)),
        rr.TimeColumn("sim_time", duration=ns.astype("timedelta64[ns]")),
    ]


class _Arrow:
    """A ready Arrow array as a component batch (``rr.ComponentBatchLike``)."""

    __slots__ = ("array",)

    def __init__(self, array: Any):
        self.array = array

    def as_arrow_array(self) -> Any:
        return self.array


class ScalarColumns:
    """``send_columns`` of scalar entities that share one set of rows: each
    entity's values as the ``Scalars`` column ``rr.Scalars.columns`` makes
    (one scalar a row, float64), the Arrow array built directly from the
    numpy values, without the archetype's per-call conversions (about half
    the cost of a scalar entity's ``send_columns``)."""

    def __init__(self, stream: Any, indexes: list[Any]):
        import rerun as rr

        self._send = stream.send_columns
        self._indexes = indexes
        self._descriptor = rr.Scalars.descriptor_scalars()
        n = len(indexes[0].as_arrow_array())
        self._offsets = np.arange(n + 1, dtype=np.int32)

    def send(self, entity: str, values: np.ndarray) -> None:
        """Send ``values`` (one a row) to ``entity``. The array must not be written
        afterwards (rerun-sdk 0.41 encodes numpy buffers later, without copying)."""
        import pyarrow as pa
        import rerun as rr

        column = rr.ComponentColumn(
            self._descriptor, _Arrow(pa.array(values, pa.float64())), offsets=self._offsets
        )
        self._send(entity, indexes=self._indexes, columns=[column])


def log_static_scene(stream: Any, shapes: list[SceneGeom]) -> None:
    """The plant's static shapes as boxes and cylinders in mm, and what never
    changes of the moving parts (``SceneColumns``), once."""
    import rerun as rr

    stream.log("scene", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    stream.log(
        "scene/README",
        rr.TextDocument("3D scene in mm, world frame {W} (z up). Scalars elsewhere are in um, deg, um/s."),
        static=True,
    )
    for g in shapes:
        path = f"{BODY_PATHS[g.body]}/{g.name}"
        color = [(np.asarray(g.rgba) * 255).astype(np.uint8)]
        if g.kind == "box":
            stream.log(
                path,
                rr.Boxes3D(centers=[g.pos * MM], half_sizes=[g.size * MM], colors=color, fill_mode="solid"),
                static=True,
            )
        elif g.kind == "cylinder":
            stream.log(
                path,
                rr.Cylinders3D(
                    lengths=[2 * g.size[1] * MM],
                    radii=[g.size[0] * MM],
                    centers=[g.pos * MM],
                    colors=color,
                    fill_mode="solid",
                ),
                static=True,
            )
    for path, style in POINTS.items():
        stream.log(path, rr.Points3D.from_fields(**style), static=True)
    for path, style in STRIPS.items():
        stream.log(path, rr.LineStrips3D.from_fields(**style), static=True)
    for path, style in BOXES.items():
        stream.log(path, rr.Boxes3D.from_fields(fill_mode="solid", **style), static=True)


_POINT_KEYS = ("P", "Q", "M", "A", "T", "O", "S", "C")
_ROW = {k: 2 * j for j, k in enumerate(_POINT_KEYS)}
"""Column of each point's x in a buffered row (y follows); then r, theta, x_q, y_p, the hinges."""
_R = 2 * len(_POINT_KEYS)
_THETA, _X_Q, _Y_P, _HINGES = _R + 1, _R + 2, _R + 3, _R + 4


class SceneColumns:
    """The moving parts of the scene, one row per scene tick, until ``send``:
    stage transform, tips P, Q, hinges, the paper's CoR A, T = P + Q - O, O, M,
    S, C, the circle of diameter PQ, the PZT sliders and the carriages.

    ``add`` keeps the points of ``points_of_pose`` and the plant's readings;
    ``send`` turns the rows into the drawn coordinates [mm] at once, by the
    same element-wise arithmetic a per-tick ``log`` would do (the same values)."""

    def __init__(self, g: StageGeometry):
        self.g = g
        self._pzt1_y = (g.d_y + 0.012) * MM
        self._pzt2_x = (g.d_x - 0.012) * MM
        self._clear()

    def _clear(self) -> None:
        self._entries: list[tuple[int, float, tuple[float, ...]]] = []
        """(tick, time, row) of each scene tick added: one append each, so that an
        interrupt (Ctrl-C) inside ``add`` leaves no half-added scene tick."""

    def add(self, tick: int, t: float, pose: Pose, sample: dict[str, float], hinges: np.ndarray) -> None:
        """The scene at control tick ``tick``, simulated time ``t`` [s]."""
        pts = points_of_pose(pose, self.g)
        row = (
            *np.concatenate([pts[k] for k in _POINT_KEYS]).tolist(),
            float(pts["r"]),
            pose.theta,
            sample["x_q"],
            sample["y_p"],
            *np.asarray(hinges, np.float64).ravel().tolist(),
        )
        self._entries.append((tick, t, row))

    def send(self, stream: Any) -> None:
        """Send the rows added since the last ``send`` as columns, one call per entity."""
        import rerun as rr

        if not self._entries:
            return
        n = len(self._entries)
        ticks, times, row_list = zip(*self._entries)
        rows = np.array(row_list, np.float64)
        idx = time_columns(list(ticks), list(times))
        z = DRAW_Z * MM
        at = lambda k: (rows[:, _ROW[k]], rows[:, _ROW[k] + 1])  # a point's x, y [m]
        zeros = np.zeros(n)

        def drawn(*keys: str, height: float = z) -> np.ndarray:
            """(n, len(keys), 3): the points at ``height`` [mm]."""
            return np.stack([np.stack([x * MM, y * MM, np.full(n, height)], -1) for x, y in map(at, keys)], 1)

        theta = rows[:, _THETA]
        send = stream.send_columns
        send(
            "scene/stage",
            indexes=idx,
            columns=rr.Transform3D.columns(
                translation=np.stack([rows[:, _ROW["O"]] * MM, rows[:, _ROW["O"] + 1] * MM, zeros], -1),
                rotation_axis_angle=_turns(theta),
            ),
        )
        hinges = rows[:, _HINGES : _HINGES + 6].reshape(n, 2, 3) * MM
        for path, v in (
            ("scene/tips", drawn("P", "Q")),
            ("scene/hinges", hinges),
            ("scene/cor_A", drawn("A")),
            ("scene/T", drawn("T")),
            ("scene/points", drawn("O", "M", "S", "C")),
        ):
            send(
                path,
                indexes=idx,
                columns=rr.Points3D.columns(positions=v.reshape(-1, 3)).partition([v.shape[1]] * n),
            )
        mx, my = at("M")
        r = rows[:, _R, None]
        circle = (
            np.stack([mx[:, None] + r * _COS, my[:, None] + r * _SIN, np.full((n, len(_COS)), DRAW_Z)], -1)
            * MM
        )
        send("scene/circle_pq", indexes=idx, columns=rr.LineStrips3D.columns(strips=_strips(circle)))
        send("scene/pq", indexes=idx, columns=rr.LineStrips3D.columns(strips=_strips(drawn("P", "Q"))))
        send(
            "scene/pzt1",
            indexes=idx,
            columns=rr.Boxes3D.columns(
                centers=np.stack([rows[:, _X_Q] * MM, np.full(n, self._pzt1_y), np.full(n, 6.0)], -1)
            ),
        )
        send(
            "scene/pzt2",
            indexes=idx,
            columns=rr.Boxes3D.columns(
                centers=np.stack([np.full(n, self._pzt2_x), rows[:, _Y_P] * MM, np.full(n, 6.0)], -1)
            ),
        )
        send(
            "scene/carriages",
            indexes=idx,
            columns=rr.Boxes3D.columns(
                centers=drawn("P", "Q", height=6.0).reshape(-1, 3),
                rotation_axis_angles=_turns(np.repeat(theta, 2)),
            ).partition([2] * n),
        )
        self._clear()


def _turns(theta: np.ndarray) -> Any:
    """Rotations by ``theta`` [rad] about z, as one Arrow array of ``RotationAxisAngle``
    (what a list of ``rr.RotationAxisAngle(axis=[0, 0, 1], radians=...)`` converts to)."""
    import pyarrow as pa
    import rerun as rr

    n = len(theta)
    axis = pa.FixedSizeListArray.from_arrays(pa.array(np.tile(np.asarray(_Z_AXIS, np.float32), n)), 3)
    kind = _arrow_type(
        rr.components.RotationAxisAngleBatch, [rr.RotationAxisAngle(axis=_Z_AXIS, radians=0.0)]
    )
    angle = pa.array(np.asarray(theta, np.float64).astype(np.float32))
    return pa.StructArray.from_arrays([axis.cast(kind.field(0).type), angle], fields=list(kind))


def _strips(v: np.ndarray) -> Any:
    """Line strips (n, points, 3) [mm] as one Arrow array of ``LineStrip3D``, one
    strip a row (what a list of (points, 3) arrays converts to, without the
    per-strip conversion)."""
    import pyarrow as pa
    import rerun as rr

    n, k, _ = v.shape
    kind = _arrow_type(rr.components.LineStrip3DBatch, [np.zeros((2, 3))])
    points = pa.FixedSizeListArray.from_arrays(pa.array(v.astype(np.float32).ravel()), 3)
    strips = pa.ListArray.from_arrays(pa.array(np.arange(n + 1, dtype=np.int32) * k), points)
    return strips.cast(kind)


_TYPES: dict[type, Any] = {}


def _arrow_type(batch: type, sample: Any) -> Any:
    """The Arrow type of a Rerun component ``batch`` (from a converted ``sample``, once)."""
    if batch not in _TYPES:
        _TYPES[batch] = batch(sample).as_arrow_array().type
    return _TYPES[batch]
