"""The dynamic twin: loads ``models/stage.xml`` and steps it at the control rate.

The plant knows nothing of the controller: each control period it takes the
two commanded tip velocities u1 = xdot_Q, u2 = ydot_P [m/s] as servo
set-point rates (or, with ``TwinParams.stick_slip`` on, hands them to the
stick-slip drive, which decides the set-point rates), steps the physics, and
exposes the ground truth. The disturbances (``plant.disturbances``) are off by
default and then leave the twin bit-identical. All physical quantities are SI.
"""

from __future__ import annotations

import logging
import math
import operator
import xml.etree.ElementTree as ET
from collections import deque
from collections.abc import Callable
from importlib.resources import files
from pathlib import Path

import mujoco
import numpy as np

from ..geometry import Pose, Tips, guide_positions, tips_from_pose
from ..params import PAD_COUNT, TwinParams
from .base import SceneGeom, SimulationError, TruthSample
from .disturbances import BRACKET_RADIUS, StickSlipDrive, bracket_point, pad_loads, pad_positions

__all__ = ["DEFAULT_MODEL_PATH", "ModelError", "SimulationError", "TruthSample", "Twin"]

DEFAULT_MODEL_PATH = Path(str(files("stage_twin.models") / "stage.xml"))
"""``models/stage.xml``, shipped as package data of ``stage_twin.models``."""

PAPER_TO_MJ_X = -1.0
"""x_B of the paper is -x of the MuJoCo stage frame (mirrored {B})."""

CARRIAGE_HOME = 0.0475
"""x_P^B = y_Q^B at home [m]: where models/stage.xml places the carriages
(their guide joints read 0 there)."""

VISUAL_GROUP = 2
"""Geom group of the ``visual`` default class in models/stage.xml."""

CONE_TYPES = {"elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC, "pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL}
"""``SolverParams.cone`` -> MuJoCo's cone type."""

JOINTS = ("stage_x", "stage_y", "stage_yaw", "guide_p", "guide_q", "pzt1_x", "pzt2_y", "hinge_p", "hinge_q")
"""The joints of models/stage.xml the twin reads and writes (qpos and dof addresses)."""

LOOP_RESIDUAL_LIMIT = 1e-6
"""A loop that opens by more than 1 um is a failed run [m]."""


class ModelError(RuntimeError):
    """The MJCF file is missing or malformed."""


log = logging.getLogger(__name__)

_MUJOCO_WARNINGS: deque[str] = deque(maxlen=16)
"""The latest texts of MuJoCo's warnings (``Twin.step`` puts them in its SimulationError)."""


def _mujoco_warning(message: str) -> None:
    """MuJoCo's warning callback (``mju_user_warning``). MuJoCo's own handler
    appends to ``MUJOCO_LOG.TXT`` in the working folder and prints to stdout;
    this keeps the text for the run that caused it (a twin step that warns
    stops the run with the text in its reason, so it reaches ``trials.csv``
    and the recording's ``run/log``) and logs it on the ``stage_twin.plant.twin``
    logger."""
    text = " ".join(str(message).split())
    _MUJOCO_WARNINGS.append(text)
    log.warning("MuJoCo: %s", text)


def route_mujoco_warnings() -> None:
    """Install ``_mujoco_warning`` as MuJoCo's warning handler (done at import;
    MuJoCo's callback is process-wide, so this is idempotent)."""
    mujoco.set_mju_user_warning(_mujoco_warning)


route_mujoco_warnings()


def stop_mujoco_profiler() -> None:
    """Switch off MuJoCo's profiler (``mjData.timer``) unless some ``mjcb_*``
    callback is set. The Python bindings install a timer callback
    (``mjcb_time``) that reads the clock twice for each of the 14 stage timers
    of every step: about 10 % of ``mj_step`` on this model (models/README.md,
    "Timestep and solver"). Nothing in stage_twin reads ``mjData.timer``;
    physics does not depend on it. ``mujoco.mj_resetCallbacks`` clears every
    ``mjcb_*`` callback (not the warning handler), hence only when none is
    set. ``mujoco.set_mjcb_time(None)`` brings the bindings' timer back."""
    getters = (
        mujoco.get_mjcb_time,
        mujoco.get_mjcb_control,
        mujoco.get_mjcb_passive,
        mujoco.get_mjcb_contactfilter,
        mujoco.get_mjcb_sensor,
        mujoco.get_mjcb_act_dyn,
        mujoco.get_mjcb_act_gain,
        mujoco.get_mjcb_act_bias,
    )
    if all(get() is None for get in getters):
        mujoco.mj_resetCallbacks()


TILT_JOINTS = ("stage_roll", "stage_pitch")
"""Hinges about the stage frame's x and y axes through O on the base plane,
added at load for the pads models only (``_load_model``)."""

CABLE_TENDONS = ("cable", "cable_bracket")
"""The spatial tendons of the fiber-optic cable (``CableParams``), loaded
only when the cable is on (``_load_model``)."""


def _load_model(
    path: Path,
    tilt: bool = False,
    edit: Callable[[mujoco.MjSpec], None] | None = None,
    cable: bool = True,
) -> mujoco.MjModel:
    """Compile the MJCF file; with ``tilt``, give the stage its roll and pitch
    freedom (TILT_JOINTS, after stage_yaw: qpos 4 and 5) so that the weight
    splits over the stage-base pads by moment balance (plant.disturbances);
    ``edit`` changes the spec before it is compiled (e.g. more samples on the
    slide, ``study.tour``). Without ``cable``, the CABLE_TENDONS are left out:
    off, they pull with zero force, yet MuJoCo computes their lengths and
    moment arms at every step (3-4 % of ``mj_step``; the trajectory is the
    same bit for bit without them)."""
    path = Path(path)
    if not path.is_file():
        raise ModelError(f"model file {path} does not exist")
    try:
        ET.parse(path)
    except ET.ParseError as exc:
        raise ModelError(f"model file {path} is not valid XML: {exc}") from None
    try:
        if not tilt and edit is None and cable:
            return mujoco.MjModel.from_xml_path(str(path))
        spec = mujoco.MjSpec.from_file(str(path))
        if not cable:
            for tendon in list(spec.tendons):
                if tendon.name in CABLE_TENDONS:
                    spec.delete(tendon)
        if tilt:
            stage = spec.body("stage")
            if stage is None:
                raise ValueError("no body 'stage'")
            before = spec.compile()
            for name, axis in zip(TILT_JOINTS, ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0))):
                joint = stage.add_joint()
                joint.name, joint.type, joint.axis = name, mujoco.mjtJoint.mjJNT_HINGE, axis
                joint.pos = (0, 0, 0)
            at = before.jnt_qposadr[mujoco.mj_name2id(before, mujoco.mjtObj.mjOBJ_JOINT, "stage_yaw")] + 1
            for key in spec.keys:
                qpos = np.asarray(key.qpos, float)
                if qpos.size == before.nq:
                    key.qpos = np.insert(qpos, at, (0.0, 0.0))
        if edit is not None:
            edit(spec)
        return spec.compile()
    except ValueError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else "unknown error"
        raise ModelError(f"model file {path} is not a valid MJCF model: {first}") from None


def has_damping(m: mujoco.MjModel) -> bool:
    """Whether any viscous damping of ``m`` (every ``*damping*`` field: dofs,
    tendons, actuators, flexes, and their polynomials) is non-zero."""
    return any(np.any(getattr(m, f)) for f in dir(m) if "damping" in f and not f.startswith("_"))


class Twin:
    """MuJoCo twin of the stage with parameters applied from ``TwinParams``."""

    def __init__(
        self,
        params: TwinParams | None = None,
        model_path: Path | str | None = None,
        seed: int | np.random.SeedSequence | None = None,
        edit: Callable[[mujoco.MjSpec], None] | None = None,
    ):
        """``seed`` drives the random disturbances (stick-slip slips); None is
        seed 0, so a twin is always a pure function of (params, seed, edit).
        ``edit`` changes the model's spec before it compiles (``_load_model``)."""
        self.params = (params or TwinParams()).validate()
        tilt = self.params.friction.model in PAD_COUNT
        path = Path(model_path) if model_path else DEFAULT_MODEL_PATH
        self.model = _load_model(path, tilt, edit, cable=self.params.cable.enabled)
        stop_mujoco_profiler()
        self._ids()
        self._apply_params()
        self.data = mujoco.MjData(self.model)
        # Views into ``data`` (its buffers live as long as it does), looked up
        # once instead of every tick.
        self._warning_count = self.data.warning.number
        self._site_xpos = self.data.site_xpos
        self._ctrl = self.data.ctrl
        self._checked = (math.nan, math.nan)
        """(data.time, loop residual) of the last ``_check``."""
        ss = self.params.stick_slip
        self.drive: StickSlipDrive | None = None
        """The stick-slip drive, when ``TwinParams.stick_slip`` is on."""
        if ss.enabled:
            rng = np.random.default_rng(0 if seed is None else seed)
            g, s = self.params.geometry, self.params.servo
            self.drive = StickSlipDrive(ss, self.params.control_period, s.max_speed, g.pzt_range, rng)
        self.reset()

    # -- set-up ---------------------------------------------------------
    def _ids(self) -> None:
        m = self.model
        name = mujoco.mj_name2id
        obj = mujoco.mjtObj
        try:
            self._q = {j: m.jnt_qposadr[name(m, obj.mjOBJ_JOINT, j)] for j in JOINTS}
            self._v = {j: m.jnt_dofadr[name(m, obj.mjOBJ_JOINT, j)] for j in JOINTS}
            self._truth_q = operator.itemgetter(
                *(
                    int(self._q[j])
                    for j in ("stage_x", "stage_y", "stage_yaw", "pzt1_x", "pzt2_y", "guide_p", "guide_q")
                )
            )
            """Picks what ``truth`` reads out of qpos, in its order."""
            self._sites = [
                (name(m, obj.mjOBJ_SITE, a), name(m, obj.mjOBJ_SITE, b))
                for a, b in (("tip_q", "carriage_q_hinge"), ("tip_p", "carriage_p_hinge"))
            ]
            self._patch = name(m, obj.mjOBJ_GEOM, "friction_patch")
            self._pads = [name(m, obj.mjOBJ_GEOM, f"pad_{i}") for i in range(1, 5)]
            self._cable_sites = [
                name(m, obj.mjOBJ_SITE, n) for n in ("cable_anchor", "cable_attach", "cable_bracket")
            ]
            self._tendons = (
                [name(m, obj.mjOBJ_TENDON, n) for n in CABLE_TENDONS] if self.params.cable.enabled else []
            )
            """The cable's tendons; none when the cable is off (``_load_model``)."""
            self._act = [name(m, obj.mjOBJ_ACTUATOR, a) for a in ("pzt1", "pzt2")]
            self._stage_body = name(m, obj.mjOBJ_BODY, "stage")
            self._sliders = [name(m, obj.mjOBJ_BODY, b) for b in ("pzt1", "pzt2")]
            self._home = name(m, obj.mjOBJ_KEY, "home")
            self._hinge_sites = {
                "p": name(m, obj.mjOBJ_SITE, "carriage_p_hinge"),
                "q": name(m, obj.mjOBJ_SITE, "carriage_q_hinge"),
            }
        except (KeyError, ValueError, IndexError):
            raise ModelError(
                "model lacks a joint, site, geom, body, actuator or the 'home' key "
                "that stage-twin needs (see models/README.md)"
            ) from None
        ids = [
            self._patch,
            *self._pads,
            *self._cable_sites,
            *self._tendons,
            self._stage_body,
            self._home,
            *self._act,
            *self._sliders,
            *(i for pair in self._sites for i in pair),
            *self._hinge_sites.values(),
        ]
        if min(ids) < 0:
            raise ModelError("model lacks a named element that stage-twin needs (see models/README.md)")
        (self._q_tip, self._q_hinge), (self._p_tip, self._p_hinge) = self._sites
        """site ids of the two loops' ends (``loop_residual``)."""

    def _apply_params(self) -> None:
        m, p = self.model, self.params
        g, f, s = p.geometry, p.friction, p.servo
        m.opt.timestep = p.timestep
        sv = p.solver
        m.opt.cone = CONE_TYPES[sv.cone]
        m.opt.noslip_iterations = sv.noslip_iterations
        m.opt.tolerance = sv.tolerance
        m.opt.iterations = sv.iterations
        # Exact savings (the same trajectory, bit for bit): the file's sensors
        # are for viewers (stage_twin reads qpos), and the two loops join every
        # DOF into one island, so island discovery only costs time. Midphase:
        # the base's plane against a BVH of the stage's 5 collision geoms
        # costs more than testing its 12 geoms' bitmasks one by one, and
        # MuJoCo sorts the contacts into the same order either way.
        m.opt.disableflags |= (
            mujoco.mjtDisableBit.mjDSBL_SENSOR
            | mujoco.mjtDisableBit.mjDSBL_ISLAND
            | mujoco.mjtDisableBit.mjDSBL_MIDPHASE
        )
        for i in range(m.neq):
            m.eq_solref[i] = (2 * p.timestep, 1.0)
        # Stage mass and inertia about its CoM (Sec. IV-D); CoM in MuJoCo frame.
        b = self._stage_body
        m.body_mass[b] = g.mass
        m.body_ipos[b][:2] = (PAPER_TO_MJ_X * g.com_body[0], g.com_body[1])
        m.body_inertia[b] = (g.inertia_c / 2, g.inertia_c / 2, g.inertia_c)
        # Stage-base friction patch at the CoM.
        m.geom_pos[self._patch][:2] = m.body_ipos[b][:2]
        if f.model == "none":
            m.geom_condim[self._patch] = 1
            m.geom_friction[self._patch] = (0.0, 0.0, 0.0)
        else:
            m.geom_condim[self._patch] = 4
            m.geom_friction[self._patch] = (f.stage_base_mu, f.torsional_mu, 0.0)
        self.pad_loads = np.zeros(0)
        """Statics normal force on each pad [N] (empty unless a pads model)."""
        if f.model in PAD_COUNT:
            self._apply_pads()
        if p.cable.enabled:
            self._apply_cable()
        # No damping anywhere (the cable's is the only one): skip MuJoCo's
        # damper pass and its velocity derivative, which would add zeros
        # (exact; ``has_damping``). Not the spring pass as well: with both
        # off MuJoCo skips all passive forces, the hinges' gravcomp too.
        if not has_damping(m):
            m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_DAMPER
        # Dry friction as stiff as the loops, so that it sticks instead of
        # acting as viscous damping, and cannot stretch a loop closure.
        for j, value in (
            ("guide_p", f.guide_force),
            ("guide_q", f.guide_force),
            ("hinge_p", f.hinge_torque),
            ("hinge_q", f.hinge_torque),
        ):
            m.dof_frictionloss[self._v[j]] = value
            m.dof_solref[self._v[j]] = (2 * p.timestep, 1.0)
        # PZT servos.
        lo, hi = g.pzt_range
        for a, body in zip(self._act, self._sliders):
            m.body_mass[body] = s.slider_mass
            m.actuator_gainprm[a][0] = s.kp
            m.actuator_biasprm[a][:3] = (0.0, -s.kp, -s.kv)
            m.actuator_ctrlrange[a] = (-s.max_speed, s.max_speed)
            m.actuator_actrange[a] = (lo, hi)
        mujoco.mj_setConst(m, mujoco.MjData(m))

    def _apply_pads(self) -> None:
        """Stage-base pads instead of the patch (FrictionParams "pads3"/"pads4"):
        each pad a contact with its own mu and the patch's softness; the stage
        has its tilt joints, so the weight splits by moment balance.
        ``pad_loads`` is what statics predicts for that split: the weight of
        everything the base carries (stage and carriages) at its centre of
        mass at home (``plant.disturbances.pad_loads``)."""
        m, f = self.model, self.params.friction
        b = self._stage_body
        d = mujoco.MjData(m)
        mujoco.mj_resetDataKeyframe(m, d, self._home)
        mujoco.mj_kinematics(m, d)
        # From body_mass itself: body_subtreemass (and so subtree_com) still
        # holds the file's masses until mj_setConst.
        subtree = [i for i in range(m.nbody) if self._in_subtree(i, b)]
        masses = np.array([m.body_mass[i] for i in subtree])
        weight = float(masses.sum()) * -float(m.opt.gravity[2])
        com_mj = masses @ d.xipos[subtree][:, :2] / masses.sum()  # stage frame = world at home
        centre_b = (m.body_ipos[b][0] / PAPER_TO_MJ_X, m.body_ipos[b][1])  # plate centre = C
        pads_b = pad_positions(f, centre_b)
        pads_mj = pads_b * (PAPER_TO_MJ_X, 1.0)
        loads = pad_loads(pads_mj, com_mj, weight)
        m.geom_contype[self._patch] = m.geom_conaffinity[self._patch] = 0
        for gid, pos, mu in zip(self._pads, pads_mj, f.pad_mus()):
            m.geom_contype[gid] = m.geom_conaffinity[gid] = 1
            m.geom_pos[gid][:2] = pos
            spin = mu * 2.0 / 3.0 * f.pad_radius
            m.geom_condim[gid] = 4 if spin > 0 else 3
            m.geom_friction[gid] = (mu, spin, 0.0)
            m.geom_solref[gid] = m.geom_solref[self._patch]
        self.pad_loads = loads

    def _in_subtree(self, body: int, root: int) -> bool:
        while body > 0:
            if body == root:
                return True
            body = self.model.body_parentid[body]
        return body == root

    def _apply_cable(self) -> None:
        """The fiber-optic cable (CableParams): a spring-damper tendon from
        the anchor to the clamp, preloaded through its rest length, and the
        bracket's one-sided spring tendon (``plant.disturbances``)."""
        m, c = self.model, self.params.cable
        anchor, attach, bracket = self._cable_sites
        m.site_pos[anchor][:2] = (c.anchor_x, c.anchor_y)
        m.site_pos[attach][:2] = (PAPER_TO_MJ_X * c.attach_x, c.attach_y)
        m.site_pos[bracket][:2] = bracket_point(c)
        line, face = self._tendons
        m.tendon_stiffness[line] = c.stiffness
        m.tendon_damping[line] = c.damping
        m.tendon_lengthspring[line] = (c.rest_length(), c.rest_length())
        m.tendon_stiffness[face] = c.bracket_stiffness
        m.tendon_damping[face] = 0.0
        m.tendon_lengthspring[face] = (BRACKET_RADIUS, BRACKET_RADIUS + 10.0)

    # -- state ----------------------------------------------------------
    def reset(self) -> None:
        """Back to the 'home' keyframe, at rest, and let the stage settle on
        the base (the patch contact takes the weight) with the PZTs held."""
        mujoco.mj_resetDataKeyframe(self.model, self.data, self._home)
        mujoco.mj_forward(self.model, self.data)
        self.time = 0.0
        self._settle()
        if self.drive is not None:
            self.drive.reset(self.data.act)

    def _settle(self, duration: float = 0.05) -> None:
        self.data.ctrl[:] = 0.0
        mujoco.mj_step(self.model, self.data, nstep=round(duration / self.params.timestep))
        self._check()
        self.data.time = 0.0

    def set_pose(self, pose: Pose) -> None:
        """Place the twin at ``pose`` at rest, PZT set-points at the matching tips."""
        mujoco.mj_resetDataKeyframe(self.model, self.data, self._home)
        tips = tips_from_pose(pose, self.params.geometry)
        x_pb, y_qb = guide_positions(pose, self.params.geometry)
        q, d = self._q, self.data
        d.qpos[q["stage_x"]], d.qpos[q["stage_y"]], d.qpos[q["stage_yaw"]] = pose.x, pose.y, pose.theta
        d.qpos[q["guide_p"]] = x_pb - CARRIAGE_HOME
        d.qpos[q["guide_q"]] = y_qb - CARRIAGE_HOME
        d.qpos[q["pzt1_x"]], d.qpos[q["pzt2_y"]] = tips.x_q, tips.y_p
        d.qpos[q["hinge_p"]] = d.qpos[q["hinge_q"]] = pose.theta
        d.act[:] = (tips.x_q, tips.y_p)
        mujoco.mj_forward(self.model, self.data)
        self._settle()
        if self.drive is not None:
            self.drive.reset(self.data.act)

    def step(self, u: np.ndarray | tuple[float, float]) -> None:
        """Hold the tip velocities u = [u1, u2] [m/s] for one control period."""
        try:
            ok = len(u) == 2 and math.isfinite(u[0]) and math.isfinite(u[1])
        except TypeError:  # not a pair of numbers
            ok = False
        if not ok:
            raise SimulationError(f"tip velocity command {u!r} is not two finite numbers")
        if self.drive is None:
            self._ctrl[:] = u
        else:
            u = np.asarray(u, float)
            self._ctrl[:] = self.drive.command(u, self.data.act.copy(), self.tip_positions())
        _MUJOCO_WARNINGS.clear()
        mujoco.mj_step(self.model, self.data, nstep=self.params.substeps)
        self._check()

    def _check(self) -> None:
        counts = self._warning_count
        if np.count_nonzero(counts):
            i = int(np.flatnonzero(counts)[0])
            text = f": {_MUJOCO_WARNINGS[-1]}" if _MUJOCO_WARNINGS else ""
            raise SimulationError(
                f"MuJoCo warning {mujoco.mjtWarning(i).name} at t = {self.data.time:.4f} s{text}"
            )
        res = self.loop_residual()
        self._checked = (self.data.time, res)  # truth() at this state reads it from here
        if not res < LOOP_RESIDUAL_LIMIT:
            raise SimulationError(
                f"loop closure opened by {res * 1e9:.1f} nm at t = {self.data.time:.4f} s "
                f"(limit {LOOP_RESIDUAL_LIMIT * 1e9:.0f} nm)"
            )

    # -- read-outs ------------------------------------------------------
    @property
    def sim_time(self) -> float:
        return float(self.data.time)

    def loop_residual(self) -> float:
        """Largest gap of the loop closures [m] (hinge point to carriage)."""
        x = self._site_xpos
        gap_q, gap_p = x[self._q_tip] - x[self._q_hinge], x[self._p_tip] - x[self._p_hinge]
        # sqrt(d . d): what np.linalg.norm computes, without its checks
        return math.sqrt(max(np.dot(gap_q, gap_q), np.dot(gap_p, gap_p)))

    def tip_positions(self) -> np.ndarray:
        """[x_Q, y_P]: the PZT slider positions [m]."""
        q, d = self._q, self.data.qpos
        return np.array([d[q["pzt1_x"]], d[q["pzt2_y"]]])

    def cable_force(self) -> np.ndarray:
        """Force of the cable (spring-damper + bracket) on the stage at its
        clamp, [F_x, F_y] in {W} [N]; zero when the cable is off."""
        d, m = self.data, self.model
        anchor, attach, bracket = self._cable_sites
        clamp = d.site_xpos[attach][:2]
        force = np.zeros(2)
        for tendon, site in zip(self._tendons, (anchor, bracket)):
            away = clamp - d.site_xpos[site][:2]
            # Passive tendon force along the tendon (> 0 lengthens it): spring + damper.
            length = d.ten_length[tendon]
            lo, hi = m.tendon_lengthspring[tendon]
            stretch = length - hi if length > hi else length - lo if length < lo else 0.0
            push = -m.tendon_stiffness[tendon] * stretch - m.tendon_damping[tendon] * d.ten_velocity[tendon]
            force += push * away / np.linalg.norm(away)
        return force

    def cable_clamp(self) -> np.ndarray:
        """The cable clamp on the stage in {W} [m] (x, y)."""
        return self.data.site_xpos[self._cable_sites[1]][:2].copy()

    def pose(self) -> Pose:
        q, d = self._q, self.data.qpos
        return Pose(float(d[q["stage_x"]]), float(d[q["stage_y"]]), float(d[q["stage_yaw"]]))

    def pose_rate(self) -> np.ndarray:
        v, d = self._v, self.data.qvel
        return np.array([d[v["stage_x"]], d[v["stage_y"]], d[v["stage_yaw"]]])

    def truth(self) -> TruthSample:
        d = self.data
        checked_at, residual = self._checked
        if checked_at != d.time:  # the state changed since the last step's check
            residual = self.loop_residual()
        qpos = d.qpos.tolist()
        x, y, theta, x_q, y_p, g_p, g_q = self._truth_q(qpos)
        set_q, set_p = d.act.tolist()
        return TruthSample(
            pose=Pose(x, y, theta),
            tips=Tips(x_q, y_p),
            y_qb=CARRIAGE_HOME + g_q,
            x_pb=CARRIAGE_HOME + g_p,
            loop_residual=residual,
            servo_error=(set_q - x_q, set_p - y_p),
        )

    def points_world(self) -> dict[str, np.ndarray]:
        """Tip sites and the sample site in world coordinates [m]."""
        m, d = self.model, self.data
        sid = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, n)
        return {n: d.site_xpos[sid(n)].copy() for n in ("tip_p", "tip_q", "sample")}

    def scene(self) -> list[SceneGeom]:
        """The named visual geoms (group 2) of the model: base plate, stage, rails, slide, sample, marks."""
        m = self.model
        out = []
        for i in range(m.ngeom):
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, i)
            kind = {mujoco.mjtGeom.mjGEOM_BOX: "box", mujoco.mjtGeom.mjGEOM_CYLINDER: "cylinder"}.get(
                mujoco.mjtGeom(m.geom_type[i])
            )
            body = {0: "world", self._stage_body: "stage"}.get(int(m.geom_bodyid[i]))
            if not name or kind is None or body is None or m.geom_group[i] != VISUAL_GROUP:
                continue
            rgba = m.mat_rgba[m.geom_matid[i]] if m.geom_matid[i] >= 0 else m.geom_rgba[i]
            out.append(
                SceneGeom(name, body, kind, m.geom_pos[i].copy(), m.geom_size[i].copy(), np.array(rgba))
            )
        return out

    def hinge_points(self) -> np.ndarray:
        return np.array([self.data.site_xpos[self._hinge_sites[k]] for k in ("p", "q")])

    def render_target(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        return self.model, self.data
