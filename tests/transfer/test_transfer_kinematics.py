import numpy as np
import pytest

from tbbf_planner.transfer.kinematics import symbolic_panda

ATOL = 1e-9


@pytest.fixture(scope="module")
def sp():
    return symbolic_panda()


def test_casadi_fk_jacobian_gravity_equal_pinocchio(sp):
    kin = sp.kin
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.uniform(kin.lower, kin.upper)
        p, R = sp.fk(q)
        X = kin.fk(q)
        np.testing.assert_allclose(np.asarray(p).ravel(), X[:3, 3], atol=ATOL, rtol=0)
        np.testing.assert_allclose(np.asarray(R), X[:3, :3], atol=ATOL, rtol=0)
        np.testing.assert_allclose(np.asarray(sp.jac(q)), kin.jacobian(q), atol=ATOL, rtol=0)
        np.testing.assert_allclose(np.asarray(sp.gravity(q)).ravel(), kin.gravity(q), atol=ATOL, rtol=0)
        w2 = float(sp.manipulability_sq(q))
        assert np.sqrt(max(w2, 0.0)) == pytest.approx(kin.manipulability(q), abs=1e-9)


def test_torque_is_gravity_minus_jacobian_transpose_wrench(sp):
    kin = sp.kin
    q = kin.q_nominal
    w = np.array([1.0, -2.0, 5.0, 0.1, 0.2, -0.3])
    tau = np.asarray(sp.torque(q, w)).ravel()
    np.testing.assert_allclose(tau, kin.gravity(q) - kin.jacobian(q).T @ w, atol=ATOL, rtol=0)


def test_collision_spheres_follow_the_links(sp):
    kin = sp.kin
    q = kin.q_nominal
    P = np.asarray(sp.spheres(q))
    assert P.shape == (3, sp.n_spheres)
    for j, s in enumerate(sp.sphere_list):
        X = kin.frame_pose(q, f"panda_joint{s.joint}")
        np.testing.assert_allclose(P[:, j], X[:3, :3] @ s.p_JS + X[:3, 3], atol=ATOL, rtol=0)


def test_the_spheres_cover_every_capsule_of_the_collision_model(sp):
    """Every point of each URDF collision capsule (cylinder and end caps) is inside a sphere of its link,
    and no sphere is more than SPHERE_COVER_SLACK larger than its capsule: a sphere clearance is a
    clearance of the geometry the simulator collides, at most that much conservative."""
    import xml.etree.ElementTree as ET

    from tbbf_planner.robot.description import rpy_to_matrix
    from tbbf_planner.transfer.kinematics import COLLISION_LINKS, SPHERE_COVER_SLACK

    kin = sp.kin
    q = kin.q_nominal
    P = np.asarray(sp.spheres(q))
    radii = sp.sphere_radii
    links = np.array([s.link for s in sp.sphere_list])
    root = ET.parse(str(kin.description.urdf_path)).getroot()
    n_caps = 0
    for link in root.findall("link"):
        if link.get("name") not in COLLISION_LINKS:
            continue
        X_WL = kin.frame_pose(q, link.get("name"))
        for col in link.findall("collision"):
            cyl = col.find("geometry").find("cylinder")
            if cyl is None:
                continue
            n_caps += 1
            org = col.find("origin")
            xyz = np.array([float(v) for v in org.get("xyz", "0 0 0").split()]) if org is not None else np.zeros(3)
            R = rpy_to_matrix([float(v) for v in org.get("rpy", "0 0 0").split()]) if org is not None else np.eye(3)
            r, L = float(cyl.get("radius")), float(cyl.get("length"))
            c = X_WL[:3, :3] @ xyz + X_WL[:3, 3]
            u, v, a = (X_WL[:3, :3] @ R).T
            th = np.linspace(0.0, 2 * np.pi, 24, endpoint=False)
            ring = np.cos(th)[:, None] * u + np.sin(th)[:, None] * v
            pts = [c + t * a + r * ring for t in np.linspace(-L / 2, L / 2, 41)]
            for end in (-1.0, 1.0):  # the end caps' hemispheres
                for phi in np.linspace(0.0, np.pi / 2, 7):
                    pts.append(c + end * (L / 2) * a + r * (np.cos(phi) * ring + end * np.sin(phi) * a))
            pts = np.concatenate(pts)
            own = np.flatnonzero(links == link.get("name"))
            gap = np.linalg.norm(pts[:, None, :] - P[:, own].T[None, :, :], axis=2) - radii[own][None, :]
            assert gap.min(axis=1).max() <= 1e-9, link.get("name")
            # the link's spheres of this capsule: centred on its axis, at most the slack larger
            on_axis = np.linalg.norm(np.cross(P[:, own].T - c, a), axis=1) < 1e-9
            assert on_axis.any()
            assert np.all(radii[own][on_axis] <= r + SPHERE_COVER_SLACK + 1e-12)
    assert n_caps >= 8


def test_the_open_fingers_are_in_the_sphere_model(sp):
    """Each finger's capsule (at the model's opening) is covered: its spheres lie along the finger, in the
    hand's links (left out in contact), the lowest reaching below the TCP."""
    from tbbf_planner.transfer.kinematics import HAND_LINKS

    kin = sp.kin
    q = kin.q_nominal
    P = np.asarray(sp.spheres(q))
    X_WE = kin.fk(q)
    for side in ("panda_leftfinger", "panda_rightfinger"):
        idx = [j for j, s in enumerate(sp.sphere_list) if s.link == side]
        assert len(idx) >= 3 and side in HAND_LINKS
        X_F = kin.frame_pose(q, side)
        local = (X_F[:3, :3].T @ (P[:, idx] - X_F[:3, 3:4])).T
        assert np.all(np.abs(np.abs(local[:, 1]) - 0.015) < 1e-9) and np.all(local[:, 2] > 0.0)
        below = (X_WE[:3, :3].T @ (P[:, idx] - X_WE[:3, 3:4]))[2] + sp.sphere_radii[idx]
        assert below.max() > 0.0  # the fingertip spheres reach past the TCP along the approach axis


def test_per_knot_vectors_mapped_over_knots_equal_the_per_configuration_functions(sp):
    """The ONE per-knot function (mapped over knots) and the KnotView slices of it equal the separate
    per-configuration functions (FK, Jacobian, gravity, spheres, manipulability, torque) to 1e-9."""
    import casadi as ca

    kin = sp.kin
    rng = np.random.default_rng(1)
    Q = rng.uniform(kin.lower, kin.upper, size=(9, 7))
    view = sp.view(ca.DM(Q.T))
    knots = [0, 3, 8, 5]
    p, R = view.fk(knots)
    P = np.asarray(view.spheres(knots))
    w2 = np.asarray(view.manipulability_sq(knots)).ravel()
    W = rng.normal(size=(6, len(knots)))
    tau = np.asarray(view.torque(knots, W))
    S = sp.n_spheres
    for j, k in enumerate(knots):
        pk, Rk = sp.fk(Q[k])
        np.testing.assert_allclose(np.asarray(p)[:, j], np.asarray(pk).ravel(), atol=ATOL, rtol=0)
        np.testing.assert_allclose(np.asarray(R)[:, 3 * j:3 * j + 3], np.asarray(Rk), atol=ATOL, rtol=0)
        np.testing.assert_allclose(P[:, S * j:S * (j + 1)], np.asarray(sp.spheres(Q[k])), atol=ATOL, rtol=0)
        assert w2[j] == pytest.approx(float(sp.manipulability_sq(Q[k])), abs=1e-12)
        np.testing.assert_allclose(tau[:, j], np.asarray(sp.torque(Q[k], W[:, j])).ravel(), atol=ATOL, rtol=0)
    Yt = np.asarray(sp.mapped("knot_torque", 9)(Q.T))
    for k in range(9):
        np.testing.assert_allclose(Yt[:7, k], kin.gravity(Q[k]), atol=ATOL, rtol=0)
        np.testing.assert_allclose(Yt[7:, k].reshape(7, 6).T, kin.jacobian(Q[k]), atol=ATOL, rtol=0)


def test_second_order_knot_kernels_equal_automatic_differentiation(sp):
    """The per-knot Hessian kernels (the LDLᵀ form of det(J Jᵀ) included) equal CasADi's Hessians of
    the per-knot vectors."""
    import casadi as ca

    kin = sp.kin
    rng = np.random.default_rng(2)
    q = ca.SX.sym("q", 7)
    yc, yt, ym = sp.knot_chain(q), sp.knot_torque(q), sp.knot_manip(q)
    mu_c, mu_t, mu_m = ca.SX.sym("a", sp.ny_chain), ca.SX.sym("b", sp.ny_torque), ca.SX.sym("c")
    B = ca.SX.sym("B", sp.chain_B_sparsity.nnz())
    Bs = ca.SX.sym("Bs", sp.sphere_B_sparsity.nnz())
    # reference: the Hessian of mu·y + ½ yᵀ B y with y = y(q) (B symmetric), by plain AD
    Bm = ca.SX(sp.chain_B_sparsity, B) + ca.SX(sp.sphere_B_sparsity, Bs)
    y0 = ca.SX.sym("y0", sp.ny_chain)
    Lc = ca.dot(mu_c, yc) + 0.5 * ca.mtimes([(yc - y0).T, Bm, yc - y0])
    ref_c = ca.Function("rc", [q, mu_c, B, Bs, y0], [ca.hessian(Lc, q)[0]])
    ref_t = ca.Function("rt", [q, mu_t], [ca.hessian(ca.dot(mu_t, yt), q)[0]])
    ref_m = ca.Function("rm", [q, mu_m], [ca.hessian(mu_m * ym, q)[0]])
    for _ in range(5):
        qq = rng.uniform(kin.lower, kin.upper)
        a, b = rng.normal(size=sp.ny_chain), rng.normal(size=sp.ny_torque)
        Bv = rng.normal(size=(12, 12))
        Bv = (Bv + Bv.T).ravel(order="F")
        Bsv = np.concatenate([((lambda M: (M + M.T).ravel(order="F"))(rng.normal(size=(3, 3)))) for _ in range(sp.n_spheres)])
        y_at = np.asarray(sp.knot_chain(qq)).ravel()
        H_ref = np.asarray(ref_c(qq, a, Bv, Bsv, y_at))
        H = np.asarray(sp.knot_chain_hess(qq, a, Bv)) + np.asarray(sp.knot_sphere_hess(qq, Bsv))
        np.testing.assert_allclose(H, H_ref, atol=1e-9 * max(1.0, np.abs(H_ref).max()), rtol=0)
        np.testing.assert_allclose(np.asarray(sp.knot_torque_hess(qq, b)), np.asarray(ref_t(qq, b)), atol=1e-9, rtol=0)
        Hm, Hm_ref = np.asarray(sp.knot_manip_hess(qq, 1.0)), np.asarray(ref_m(qq, 1.0))
        np.testing.assert_allclose(Hm, Hm_ref, atol=1e-9 * max(1e-3, np.abs(Hm_ref).max()), rtol=0)


def test_compiled_kernels_match_the_interpreted_ones(monkeypatch, tmp_path):
    """The derivative kernels built to C give the SX virtual machine's numbers; with TBBF_CODEGEN=0 (or
    no compiler) the SX function itself is returned."""
    import casadi as ca

    from tbbf_planner.transfer.kinematics import COMPILED_KERNELS, compiled, symbolic_panda

    sp = symbolic_panda()
    q = ca.SX.sym("q", 7)
    f = ca.Function("probe_kernel", [q], [ca.vertcat(ca.sin(q[0]) * q[1], ca.cos(q[2] + q[3]) ** 2)])
    monkeypatch.setenv("TBBF_CACHE_DIR", str(tmp_path))
    g = compiled(f)
    x = np.linspace(-1.0, 1.0, 7)
    assert np.array_equal(np.asarray(f(x)), np.asarray(g(x)))
    if g is not f:  # a compiler was found: the library is cached under TBBF_CACHE_DIR and reused
        assert list(tmp_path.rglob("probe_kernel_*.so"))
    monkeypatch.setenv("TBBF_CODEGEN", "0")
    assert compiled(f) is f
    # the planner's own kernels (as the process built them) against interpreted ones built now
    from tbbf_planner.transfer.kinematics import SymbolicPanda

    plain = SymbolicPanda()
    rng = np.random.default_rng(0)
    for name in COMPILED_KERNELS:
        a, b = getattr(sp, name), getattr(plain, name)
        args = [rng.uniform(-1.0, 1.0, a.size_in(i)) for i in range(a.n_in())]
        assert np.allclose(np.asarray(a(*args)), np.asarray(b(*args)), rtol=1e-12, atol=1e-12), name
