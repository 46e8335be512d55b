"""The Panda's kinematics and gravity as CasADi expressions, built from the Pinocchio model.

Pinocchio's pip wheel has no ``pinocchio.casadi``, so the chain is rebuilt here from the model the rest
of the project uses (:class:`tbbf_planner.robot.PandaKinematics`): each joint's placement in its parent
(``model.jointPlacements``), its axis (all seven Panda joints are ``JointModelRZ``: about local z), the
TCP frame's placement, the link inertias (mass, centre of mass) and gravity. Tests compare with Pinocchio
to 1e-9.

Collision geometry is the URDF's own primitive collision model (``panda_collision.urdf``: each link a
cylinder with a sphere at both ends, i.e. a capsule), resampled as spheres that COVER each capsule:
centres evenly spaced along its axis from end to end, ``d`` apart, each of radius ``sqrt(r² + (d/2)²)``
(the capsule's cross-section halfway between two centres is inside both spheres), with ``d`` the largest
spacing that keeps that radius within :data:`SPHERE_COVER_SLACK` of the capsule's. A clearance of the
spheres is then a clearance of the capsules the simulator collides (the same URDF), at most that slack
conservative (spheres of the capsule's own radius one radius apart would leave the capsule up to 0.13 r
outside them). Only links 3..7, the hand and its two fingers (locked at the model's opening, the widest)
are kept: links 0..2 stay around the base column, which no object or table point can reach inside the
workspace. The fingers are part of the hand (:data:`HAND_LINKS`): where the hand works in contact
(Grasp, Use, Release) the clearance families leave them out, as they touch what they grasp; everywhere
else they keep the clearance like the links.

Everything is exposed as :class:`casadi.Function` objects of one configuration ``q (7,)`` and their
``map`` over knots; the same functions evaluate numbers (numpy / DM in) and expressions (MX in), which is
how the optimiser and the report share one evaluation. The families read the kinematics through
:class:`KnotView`, which slices the per-knot vectors ``knot_chain`` (TCP pose, sphere centres; every
knot), ``knot_torque`` (gravity, Jacobian) and ``knot_manip`` (det J Jᵀ) — or, in the CasADi back-end's
lifted formulation, symbols standing for them (:meth:`SymbolicPanda.bind`). The ``*_jac`` / ``*_hess``
kernels give each knot's first and second derivatives for the Jacobian and the Hessian of the
Lagrangian assembled knot by knot.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from tbbf_planner.errors import ModelError
from tbbf_planner.robot.description import rpy_to_matrix

if TYPE_CHECKING:
    from tbbf_planner.robot import PandaKinematics

__all__ = ["SymbolicPanda", "KnotView", "CollisionSphere", "symbolic_panda", "HAND_LINKS"]

log = logging.getLogger(__name__)

#: Links whose collision capsules become spheres (see module docstring).
COLLISION_LINKS = ("panda_link3", "panda_link4", "panda_link5", "panda_link6", "panda_link7", "panda_hand",
                   "panda_leftfinger", "panda_rightfinger")
#: m: how much larger than its capsule's radius a covering sphere may be (see module docstring); it sets
#: the spheres' spacing (40 spheres for the Panda's capsules)
SPHERE_COVER_SLACK = 0.003
#: The links that make the hand: in contact segments they may touch (see module docstring).
HAND_LINKS = ("panda_hand", "panda_leftfinger", "panda_rightfinger")


@dataclass(frozen=True)
class CollisionSphere:
    """A sphere of radius ``radius`` m centred at ``p_JS (3,)`` m in the frame of joint ``joint`` (1..7)."""

    link: str
    joint: int
    p_JS: np.ndarray
    radius: float


def _capsule_spheres(urdf_path, kin) -> list[CollisionSphere]:
    pin = kin._pin
    model = kin.model
    try:
        root = ET.parse(str(urdf_path)).getroot()
    except (OSError, ET.ParseError) as exc:
        raise ModelError(f"cannot read the URDF ({exc})", file=urdf_path) from exc
    out: list[CollisionSphere] = []
    for link in root.findall("link"):
        name = link.get("name")
        if name not in COLLISION_LINKS:
            continue
        frame = model.frames[model.getFrameId(name)]
        X_JL = frame.placement.homogeneous
        for col in link.findall("collision"):
            geo = col.find("geometry")
            cyl = geo.find("cylinder") if geo is not None else None
            if cyl is None:
                continue  # the end spheres are part of the capsule below
            org = col.find("origin")
            xyz = np.array([float(v) for v in (org.get("xyz", "0 0 0") if org is not None else "0 0 0").split()])
            rpy = [float(v) for v in (org.get("rpy", "0 0 0") if org is not None else "0 0 0").split()]
            r, length = float(cyl.get("radius")), float(cyl.get("length"))
            axis = rpy_to_matrix(rpy)[:, 2]
            # covering spheres: spacing d with sqrt(r² + d²/4) <= r + slack
            d_max = 2.0 * np.sqrt(2.0 * r * SPHERE_COVER_SLACK + SPHERE_COVER_SLACK ** 2)
            n = max(2, int(np.ceil(length / d_max - 1e-9)) + 1)
            r_cover = float(np.sqrt(r ** 2 + (0.5 * length / (n - 1)) ** 2))
            for s in np.linspace(-length / 2, length / 2, n):
                p_L = xyz + s * axis
                p_J = X_JL[:3, :3] @ p_L + X_JL[:3, 3]
                out.append(CollisionSphere(name, int(frame.parentJoint), p_J, r_cover))
    if not out:
        raise ModelError("no collision cylinders found for the Panda links", file=urdf_path,
                         expected=f"<collision><cylinder> on {', '.join(COLLISION_LINKS)}")
    del pin
    return out


def _check_serial_rz(model) -> None:
    """Raise :class:`ModelError` unless ``model`` is a serial chain of revolute joints about z."""
    for j in range(1, model.njoints):
        if model.joints[j].shortname() != "JointModelRZ":
            raise ModelError(f"joint {model.names[j]} is {model.joints[j].shortname()}",
                             expected="revolute joints about z (JointModelRZ)")
        if model.parents[j] != j - 1:
            raise ModelError("the model is not a serial chain", field=model.names[j])


def _chain_expressions(kin: PandaKinematics, q):
    """The kinematic chain of ``q (7,)`` (SX): ``(frames, p_WE, R_WE, J, tau_g)`` with ``frames`` the
    joints' ``X_W_Ji`` (4 x 4 each), the TCP pose, its Jacobian ``[v; w]`` in W and the generalised
    gravity (the gradient of the potential energy)."""
    model = kin.model
    X = ca.SX.eye(4)
    frames = []  # X_W_Ji as SX 4x4
    for j in range(1, 8):
        Xp = ca.DM(model.jointPlacements[j].homogeneous)
        c, s = ca.cos(q[j - 1]), ca.sin(q[j - 1])
        Rz = ca.vertcat(ca.horzcat(c, -s, 0, 0), ca.horzcat(s, c, 0, 0), ca.horzcat(0, 0, 1, 0),
                        ca.horzcat(0, 0, 0, 1))
        X = ca.mtimes(ca.mtimes(X, Xp), Rz)
        frames.append(X)
    tcp = model.frames[kin.tcp_frame_id]
    X_WE = ca.mtimes(frames[int(tcp.parentJoint) - 1], ca.DM(tcp.placement.homogeneous))
    p_WE, R_WE = X_WE[:3, 3], X_WE[:3, :3]
    # Jacobian [v; w]: revolute joints about their local z
    Jv, Jw = [], []
    for Xj in frames:
        z, pj = Xj[:3, 2], Xj[:3, 3]
        Jw.append(z)
        Jv.append(ca.cross(z, p_WE - pj))
    J = ca.vertcat(ca.horzcat(*Jv), ca.horzcat(*Jw))
    gvec = np.asarray(model.gravity.linear)
    V = 0
    for j in range(1, 8):
        inertia = model.inertias[j]
        c_W = ca.mtimes(frames[j - 1], ca.DM(np.r_[inertia.lever, 1.0]))[:3]
        V = V - inertia.mass * ca.dot(ca.DM(gvec), c_W)
    return frames, p_WE, R_WE, J, ca.gradient(V, q)


def _block_sparsity(blocks, n: int):
    """The ``(n, n)`` sparsity with dense square blocks ``(offset, size)`` on the diagonal."""
    r_, c_ = [], []
    for o, m in blocks:
        for j in range(m):
            for i in range(m):
                r_.append(o + i)
                c_.append(o + j)
    return ca.Sparsity.triplet(n, n, r_, c_)


class SymbolicPanda:
    """CasADi functions of the Panda's 7 arm joints (same model as :class:`PandaKinematics`).

    Attributes (all :class:`casadi.Function`, input ``q`` (7,) rad):
        fk: ``q -> (p_WE (3,), R_WE (3, 3))``.
        jac: ``q -> J (6, 7)``, rows ``[v; w]`` in W at the TCP origin.
        gravity: ``q -> tau_g (7,)`` N·m, generalised gravity (Pinocchio's ``computeGeneralizedGravity``).
        spheres: ``q -> P (3, S)`` m, collision sphere centres in W; ``sphere_radii`` ``(S,)`` m.
        manipulability_sq: ``q -> det(J Jᵀ)`` (Yoshikawa's manipulability squared).
        torque: ``(q, w_W (6,)) -> tau (7,)`` N·m that hold ``q`` static while the environment applies the
            wrench ``w_W = [f; m]`` on the hand at the TCP (in W): ``g(q) - Jᵀ w``.
    """

    def __init__(self, kin: PandaKinematics | None = None) -> None:
        if kin is None:
            from tbbf_planner.robot import PandaKinematics  # pinocchio: loaded with the first model

            kin = PandaKinematics()
        self.kin = kin
        self._mapped: dict[tuple[str, int], ca.Function] = {}
        _check_serial_rz(kin.model)
        q = ca.SX.sym("q", 7)
        frames, p_WE, R_WE, J, tau_g = _chain_expressions(kin, q)
        self.sphere_list = _capsule_spheres(kin.description.urdf_path, kin)
        cols = [ca.mtimes(frames[s.joint - 1], ca.DM(np.r_[s.p_JS, 1.0]))[:3] for s in self.sphere_list]
        P = ca.horzcat(*cols)
        self.sphere_radii = np.array([s.radius for s in self.sphere_list])
        self.n_spheres = len(self.sphere_list)
        JJt = ca.mtimes(J, J.T)
        self._configuration_functions(q, p_WE, R_WE, J, JJt, tau_g, P)
        # per-knot kinematic vectors (one Function of ONE configuration each, mapped over knots):
        #   y_chain  = [p_WE (3); vec R_WE (9, column-major); vec P_WS (3S, sphere-major)]  every knot
        #   y_torque = [tau_g (7); vec J (42, column-major)]       knots with torque rows
        #   y_manip  = [det(J Jᵀ)]                                  knots with singularity rows
        y_c = ca.vertcat(p_WE, ca.vec(R_WE), ca.vec(P))
        y_t = ca.vertcat(tau_g, ca.vec(J))
        y_m = ca.det(JJt)
        self.ny_chain, self.ny_torque = int(y_c.shape[0]), int(y_t.shape[0])
        self.knot_chain = ca.Function("knot_chain", [q], [y_c], ["q"], ["y"])
        self.knot_torque = ca.Function("knot_torque", [q], [y_t], ["q"], ["y"])
        self.knot_manip = ca.Function("knot_manip", [q], [y_m], ["q"], ["y"])
        self._second_order_kernels(q, y_c, y_t, JJt, P)
        self.knot_chain_jac = ca.Function("knot_chain_jac", [q], [ca.densify(ca.jacobian(y_c, q))], ["q"], ["dy_dq"])
        # the TCP pose rows of y_chain only (the objective's gradient), and y_chain's values compiled (the
        # lifted NLP, whose derivatives are all assembled from the kernels, never differentiates them)
        self.knot_pose_jac = ca.Function("knot_pose_jac", [q], [ca.densify(ca.jacobian(y_c[:12], q))], ["q"],
                                         ["dy_dq"])
        self.knot_chain_value = ca.Function("knot_chain_value", [q], [y_c], ["q"], ["y"])
        self.knot_torque_jac = ca.Function("knot_torque_jac", [q], [ca.densify(ca.jacobian(y_t, q))], ["q"], ["dy_dq"])
        self.knot_manip_jac = ca.Function("knot_manip_jac", [q], [ca.densify(ca.jacobian(y_m, q))], ["q"], ["dy_dq"])
        self._dynamics_hessian_kernels(q, y_t, JJt)
        log.debug("SymbolicPanda: %d collision spheres", self.n_spheres)
        for name in COMPILED_KERNELS:
            # the chain's values with their first reverse derivative (CasADi builds a gradient of the NLP)
            setattr(self, name, compiled(getattr(self, name), with_reverse=name == "knot_chain_value"))

    def _configuration_functions(self, q, p_WE, R_WE, J, JJt, tau_g, P) -> None:
        """The functions of one configuration: ``fk``, ``jac``, ``gravity``, ``spheres``, ``chain``,
        ``manipulability_sq``, ``torque``."""
        self.fk = ca.Function("fk", [q], [p_WE, R_WE], ["q"], ["p_WE", "R_WE"])
        self.jac = ca.Function("tcp_jacobian", [q], [J], ["q"], ["J"])
        self.gravity = ca.Function("gravity", [q], [tau_g], ["q"], ["tau_g"])
        self.spheres = ca.Function("spheres", [q], [P], ["q"], ["P_WS"])
        self.chain = ca.Function("chain", [q], [p_WE, R_WE, P], ["q"], ["p_WE", "R_WE", "P_WS"])
        self.manipulability_sq = ca.Function("manipulability_sq", [q], [ca.det(JJt)], ["q"], ["w2"])
        w = ca.SX.sym("w", 6)
        self.torque = ca.Function("torque", [q, w], [tau_g - ca.mtimes(J.T, w)], ["q", "wrench_W"], ["tau"])

    def _second_order_kernels(self, q, y_c, y_t, JJt, P) -> None:
        """The chain's second-order per-knot kernels, for a Hessian of the Lagrangian L assembled knot by
        knot: ``H_k = (dy/dq)ᵀ B (dy/dq) + sum_j mu_j d²y_j/dq²``, ``mu = dL/dy``, ``B = d²L/dy²``.

        Every family's rows are linear in y except squared TCP distances and sphere-centre distances
        (held-object centres are linear in p, R), so B has a fixed pattern: the (p, R) block (12 x 12),
        kernel ``knot_chain_hess`` (every knot), and one 3 x 3 block per arm sphere centre, kernel
        ``knot_sphere_hess`` (only knots with sphere-distance rows). The torque and manipulability rows
        are linear in their y, so only their mu terms appear (:meth:`_dynamics_hessian_kernels`)."""
        S, nyc = self.n_spheres, self.ny_chain
        self.chain_B_sparsity = _block_sparsity([(0, 12)], nyc)
        self.sphere_B_sparsity = _block_sparsity([(12 + 3 * s, 3) for s in range(S)], nyc)
        mu_c = ca.SX.sym("mu", nyc)
        Bnz = ca.SX.sym("B", self.chain_B_sparsity.nnz())
        J_pR = ca.jacobian(y_c[:12], q)
        Hc = ca.mtimes([J_pR.T, ca.reshape(Bnz, 12, 12), J_pR]) \
            + ca.hessian(ca.dot(mu_c, y_c), q)[0]
        self.knot_chain_hess = ca.Function("knot_chain_hess", [q, mu_c, Bnz], [ca.densify(Hc)],
                                           ["q", "mu", "B_nz"], ["H"])
        Bs = ca.SX.sym("B", self.sphere_B_sparsity.nnz())
        J_P = ca.jacobian(ca.vec(P), q)  # (3S, 7)
        Hs = 0
        for s_ in range(S):
            Js = J_P[3 * s_:3 * s_ + 3, :]
            Hs = Hs + ca.mtimes([Js.T, ca.reshape(Bs[9 * s_:9 * s_ + 9], 3, 3), Js])
        self.knot_sphere_hess = ca.Function("knot_sphere_hess", [q, Bs], [ca.densify(Hs)], ["q", "B_nz"], ["H"])

    def _dynamics_hessian_kernels(self, q, y_t, JJt) -> None:
        """``knot_torque_hess`` and ``knot_manip_hess``: the mu terms of the torque and manipulability
        rows. The Hessian of det(J Jᵀ) goes through an LDLᵀ factorisation (J Jᵀ is symmetric positive
        definite away from singularities): the same function as ca.det's cofactor expansion, about 6 times
        fewer instructions for its second derivatives; rows, report and first derivatives keep ca.det."""
        mu_t = ca.SX.sym("mu", self.ny_torque)
        self.knot_torque_hess = ca.Function("knot_torque_hess", [q, mu_t], [ca.densify(ca.hessian(ca.dot(mu_t, y_t), q)[0])],
                                            ["q", "mu"], ["H"])
        mu_m = ca.SX.sym("mu")
        self.knot_manip_hess = ca.Function("knot_manip_hess", [q, mu_m],
                                           [ca.densify(ca.hessian(mu_m * _ldl_det(JJt), q)[0])], ["q", "mu"], ["H"])

    def view(self, Q) -> "KnotView":
        """Per-knot quantities of ``Q (7, N)`` computed once and shared by every family evaluated on the
        same ``Q`` object (so an expression graph holds each knot's kinematic chain once)."""
        last = getattr(self, "_last_view", None)
        if last is not None and last.Q is Q:
            return last
        self._last_view = KnotView(self, Q)
        return self._last_view

    def bind(self, Q, Y_chain, Y_torque=None, torque_knots=(), Y_manip=None, manip_knots=()) -> "KnotView":
        """Make :meth:`view` of ``Q`` read the per-knot kinematics from the given matrices (symbols of a
        lifted formulation: ``Y_chain (ny_chain, N)``, ``Y_torque (ny_torque, len(torque_knots))``,
        ``Y_manip (1, len(manip_knots))``) instead of computing them from ``Q``; the families' code is the
        same either way."""
        self._last_view = KnotView(self, Q, Y_chain, Y_torque, torque_knots, Y_manip, manip_knots)
        return self._last_view

    def unbind(self) -> None:
        self._last_view = None

    #: mapped functions kept by :meth:`mapped`
    N_MAPPED = 16

    def mapped(self, name: str, n: int):
        """``getattr(self, name).map(n)``: the function over ``n`` knots (inputs ``(7, n)``, outputs stacked
        horizontally); the last :data:`N_MAPPED` asked for are kept."""
        key = (name, int(n))
        f = self._mapped.pop(key, None)
        if f is None:
            f = getattr(self, name).map(n)
        self._mapped[key] = f  # most recently used last
        while len(self._mapped) > self.N_MAPPED:
            del self._mapped[next(iter(self._mapped))]
        return f


#: The kernels of the lifted formulation (IPOPT's constraint Jacobian, objective gradient and Hessian of
#: the Lagrangian, evaluated at every iteration, and the chain's values) that :func:`compiled` turns into
#: C; ``knot_chain`` and the other value kernels stay CasADi SX functions, which CasADi differentiates
#: (the plain formulation, the Drake back-end).
COMPILED_KERNELS = ("knot_chain_jac", "knot_pose_jac", "knot_torque_jac", "knot_manip_jac", "knot_chain_hess",
                    "knot_sphere_hess", "knot_torque_hess", "knot_manip_hess", "knot_chain_value")


def _kernel_cache() -> Path:
    root = os.environ.get("TBBF_CACHE_DIR") or os.path.join(os.environ.get("XDG_CACHE_HOME") or
                                                            os.path.expanduser("~/.cache"), "tbbf_planner")
    return Path(root) / f"casadi-{ca.__version__}"


def compiled(f, with_reverse: bool = False):
    """``f`` (an SX :class:`casadi.Function`) as C: generated with CasADi's code generator, built once
    with the system C compiler (``cc -O1``) into a shared library cached under ``TBBF_CACHE_DIR``
    (default ``~/.cache/tbbf_planner``), keyed by the function's serialised graph, and loaded as a
    :func:`casadi.external`. The same arithmetic as the SX virtual machine (no fast-math): 3-10 times
    faster on the derivative kernels, which IPOPT evaluates at every iteration. ``with_reverse``: the
    library also holds ``f``'s first reverse derivative (``adj1_<name>``, which CasADi's external loader
    finds), so the loaded function can be differentiated once in reverse mode. Returns ``f`` itself
    where no compiler is found, the build fails, or ``TBBF_CODEGEN=0``."""
    if os.environ.get("TBBF_CODEGEN", "1") == "0":
        return f
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        log.info("no C compiler: CasADi kernels stay interpreted")
        return f
    name = f.name()
    key = hashlib.sha1((f.serialize() + ("+adj1" if with_reverse else "")).encode()).hexdigest()[:16]
    lib = _kernel_cache() / f"{name}_{key}.so"
    try:
        if not lib.exists():
            lib.parent.mkdir(parents=True, exist_ok=True)
            log.info("compiling the CasADi kernel %s once (cached in %s)", name, lib.parent)
            with tempfile.TemporaryDirectory(dir=lib.parent) as tmp:
                src = os.path.join(tmp, f"{name}.c")
                cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
                cg.add(f)
                if with_reverse:  # "adj1_<name>": CasADi's external loader finds it, f becomes differentiable
                    cg.add(f.reverse(1))
                cg.generate(tmp + os.sep)
                out = os.path.join(tmp, f"{name}.so")
                subprocess.run([cc, "-O1", "-fPIC", "-shared", src, "-o", out, "-lm"], check=True,
                               capture_output=True, timeout=600)
                os.replace(out, lib)  # atomic: a concurrent process loads a complete library or builds its own
        return ca.external(name, str(lib))
    except (OSError, subprocess.SubprocessError, RuntimeError) as exc:
        log.warning("CasADi kernel %s not compiled (%s); it stays interpreted", name, exc)
        return f


def _ldl_det(A, eps: float = 1e-12):
    """``det(A)`` of a symmetric positive definite ``A`` as the product of its LDLᵀ pivots (pivots used as
    divisors are floored at ``eps``, which only matters at an exact singularity)."""
    n = A.shape[0]
    L = [[None] * n for _ in range(n)]
    D = [None] * n
    for j in range(n):
        D[j] = A[j, j] - sum((L[j][k] ** 2 * D[k] for k in range(j)), 0)
        dj = ca.fmax(D[j], eps)
        for i in range(j + 1, n):
            L[i][j] = (A[i, j] - sum((L[i][k] * L[j][k] * D[k] for k in range(j)), 0)) / dj
    out = 1
    for d in D:
        out = out * d
    return out


@functools.lru_cache(maxsize=1)
def symbolic_panda() -> SymbolicPanda:
    """The default model's :class:`SymbolicPanda` (built once per process, about 0.1 s)."""
    return SymbolicPanda()


class KnotView:
    """Kinematics of all knots of one ``Q (7, N)`` (CasADi MX/SX/DM), sliced from the per-knot vectors of
    :attr:`SymbolicPanda.knot_chain` (every knot, evaluated once), :attr:`SymbolicPanda.knot_torque` and
    :attr:`SymbolicPanda.knot_manip` (only at the requested knots). With ``Y_chain`` / ``Y_torque`` /
    ``Y_manip`` given (:meth:`SymbolicPanda.bind`) the same slices are taken from those matrices.

    Numbers are sliced in numpy (much faster than CasADi for long index lists; a ``DM``'s numpy copy
    costs about 40 ns an entry, so the view keeps those of the last few it sliced)."""

    #: numpy copies kept by :meth:`numpy`
    N_NUMPY = 4

    def __init__(self, sp: SymbolicPanda, Q, Y_chain=None, Y_torque=None, torque_knots=(), Y_manip=None,
                 manip_knots=()) -> None:
        self.sp, self.Q = sp, Q
        self.n = int(Q.shape[1])
        self._Yc = Y_chain
        self._bound = {"knot_torque": (Y_torque, {int(k): j for j, k in enumerate(torque_knots)}),
                       "knot_manip": (Y_manip, {int(k): j for j, k in enumerate(manip_knots)})}
        if Y_chain is None:
            self._bound = {}
        self._numpy: list[tuple[ca.DM, np.ndarray]] = []

    def numpy(self, M: ca.DM) -> np.ndarray:
        """``M.full()``, kept for the next slices of the same ``M``."""
        for D, A in self._numpy:
            if D is M:
                return A
        A = M.full()
        self._numpy.insert(0, (M, A))
        del self._numpy[self.N_NUMPY:]
        return A

    def take(self, M, rows, cols):
        """``M[rows, cols]`` (CasADi slicing); numbers are sliced in numpy and come back as a ``DM`` — the
        same values either way."""
        if isinstance(M, ca.DM):
            A = self.numpy(M)
            r = rows if isinstance(rows, slice) else np.asarray(rows, int)
            c = cols if isinstance(cols, slice) else np.asarray(cols, int)
            out = A[r][:, c] if not isinstance(r, slice) and not isinstance(c, slice) else A[r, c]
            return ca.DM(np.atleast_2d(out) if out.ndim < 2 else out)
        return M[rows, cols]

    def chain(self):
        """``Y_chain (ny_chain, N)``."""
        if self._Yc is None:
            self._Yc = self.sp.mapped("knot_chain", self.n)(self.Q)
        return self._Yc

    def fk(self, knots) -> tuple:
        """``(p (3, K), R (3, 3K))`` at ``knots``."""
        Y = self.chain()
        knots = [int(k) for k in knots]
        R = self.take(Y, slice(3, 12), knots)  # (9, K) column-major per knot == [R_0, R_1, ...] after reshape
        return self.take(Y, slice(0, 3), knots), ca.reshape(R, 3, 3 * len(knots))

    def spheres(self, knots):
        """Sphere centres ``(3, S*K)`` at ``knots`` (knot-major)."""
        Y = self.chain()
        S = self.sp.n_spheres
        knots = [int(k) for k in knots]
        return ca.reshape(self.take(Y, slice(12, 12 + 3 * S), knots), 3, S * len(knots))

    def _per_knot(self, name, knots):
        knots = [int(k) for k in knots]
        if name in self._bound:
            Y, col = self._bound[name]
            missing = [k for k in knots if k not in col]
            if Y is None or missing:
                raise KeyError(f"{name} of knots {missing[:5]} not bound")
            return self.take(Y, slice(None), [col[k] for k in knots])
        return self.sp.mapped(name, len(knots))(self.take(self.Q, slice(None), knots))

    def manipulability_sq(self, knots):
        """``det(J Jᵀ)`` ``(1, K)``."""
        return self._per_knot("knot_manip", knots)

    def torque(self, knots, W):
        """``g(q) - Jᵀ w`` ``(7, K)`` for wrenches ``W (6, K)``."""
        D = self._per_knot("knot_torque", knots)
        tau = D[0:7, :]
        W = ca.DM(W) if isinstance(W, np.ndarray) else W
        for r in range(6):
            tau = tau - self.take(D, [7 + 6 * j + r for j in range(7)], slice(None)) * ca.repmat(W[r, :], 7, 1)
        return tau
