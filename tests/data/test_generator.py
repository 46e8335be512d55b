"""Physical consistency of generated demonstrations (every task, both scenarios)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tbbf_planner.data.generator import GeneratorConfig, generate_dataset, generate_demonstration
from tbbf_planner.data.tasks import NOVEL_TASKS, TASKS, TRAINING_TASKS, get_task
from tbbf_planner.demo import Demonstration
from tbbf_planner.robot import PandaKinematics
from tbbf_planner.therbligs import Therblig, labels_to_segments, segments_to_labels

FK_POSITION_TOL = 1e-3  # m, stored TCP position vs FK(q)
FK_ROTATION_TOL = 1e-3  # rad
DQ_RMS_TOL = 0.05  # rad/s, stored joint speed vs central difference of q (noise + O(dt^2))


@pytest.fixture(scope="module")
def kin():
    return PandaKinematics()


@pytest.fixture(scope="module")
def demos(kin):
    out = {}
    for i, task in enumerate(TASKS):
        scenario = "com" if i % 2 else "sim"
        out[task] = generate_demonstration(task, scenario, seed=7, kin=kin)
    return out


def test_task_library_shape():
    assert len(TRAINING_TASKS) == 6 and len(NOVEL_TASKS) == 5
    for name, task in TASKS.items():
        assert len(task.steps) > 10, f"{name} is not long-horizon"
        assert {s.therblig for s in task.steps} >= {Therblig.REST, Therblig.TRANSPORT_EMPTY, Therblig.GRASP,
                                                    Therblig.TRANSPORT_LOADED, Therblig.RELEASE}
    # every novel task has a Use pattern no training task has: its motion, high force (> 20 N), scooping

    def signatures(name):
        return {(s.motion, float(s.params.get("force", 0.0)) > 20.0, "scoop_force" in s.params)
                for s in get_task(name).steps if s.therblig is Therblig.USE}

    seen = set().union(*(signatures(t) for t in TRAINING_TASKS))
    for t in NOVEL_TASKS:
        assert signatures(t) - seen, f"{t} has no Use pattern beyond the training tasks"


def test_shapes_limits_and_time(demos, kin):
    for task, d in demos.items():
        assert d.states.shape == (600, 26) and d.t.shape == (600,)
        np.testing.assert_allclose(np.diff(d.t), 0.1)
        assert d.image is not None and d.image.dtype == np.uint8 and d.image.ndim == 3
        lim = kin.limits
        assert (d.q >= lim.q_min).all() and (d.q <= lim.q_max).all(), task
        assert (np.abs(d.dq) <= lim.dq_max).all(), task


def test_dq_is_derivative_of_q(demos):
    for task, d in demos.items():
        central = np.gradient(d.q, d.t, axis=0)
        rms = np.sqrt(np.mean((d.dq - central) ** 2))
        assert rms < DQ_RMS_TOL, (task, rms)


def test_stored_pose_is_fk_of_q(demos, kin):
    for task, d in demos.items():
        X = kin.fk_batch(d.q)
        assert np.abs(X[:, :3, 3] - d.p_WE).max() < FK_POSITION_TOL, task
        R = Rotation.from_rotvec(d.rvec_WE).as_matrix()
        ang = Rotation.from_matrix(np.einsum("nji,njk->nik", R, X[:, :3, :3])).magnitude()
        assert ang.max() < FK_ROTATION_TOL, task
        # the rotation vector is unwrapped: no jumps of ~2 pi between frames
        assert np.abs(np.diff(d.rvec_WE, axis=0)).max() < 1.0, task


def test_labels_segments_and_bindings(demos):
    for task, d in demos.items():
        segs = labels_to_segments(d.labels)
        np.testing.assert_array_equal(segments_to_labels(segs, d.n_frames), d.labels)
        assert segs[0].therblig is Therblig.REST and segs[-1].therblig is Therblig.REST
        assert all(s.length >= 4 for s in segs), task
        bound = d.segments
        assert [s.therblig for s in bound] == [s.therblig for s in segs]
        for s in bound:
            if s.therblig in (Therblig.GRASP, Therblig.USE, Therblig.RELEASE):
                assert s.obj in d.meta["task_objects"], (task, s)


def test_wrench_carries_payload_and_contact(demos):
    g = 9.81
    d = demos["paper_stamping"]
    f = d.states[:, 20:23]
    use = d.labels == int(Therblig.USE)
    # stamping presses hard: tens of newtons against the hand during Use, little elsewhere
    assert np.linalg.norm(f[use], axis=1).max() > 20.0
    rest = d.labels == int(Therblig.REST)
    assert np.linalg.norm(f[rest], axis=1).max() < 3.0
    # pouring: the held cup's weight is felt while transporting it (the cup's mass is drawn per
    # demonstration with GeneratorConfig.payload_mass_range; it carries 0.2, 0.1 and 0 kg of grains in turn)
    d = demos["cup_pouring"]
    m_cup = {o.spec.name: o.spec.mass for o in d.scene_obj().objects}["cup"]
    tl = d.labels == int(Therblig.TRANSPORT_LOADED)
    f_norm = np.linalg.norm(d.states[:, 20:23], axis=1)
    assert np.median(f_norm[tl]) > 0.6 * (m_cup + 0.1) * g


def test_same_seed_same_demo_and_different_seed_differs(kin):
    a = generate_demonstration("surface_wiping", "com", 3, kin=kin)
    b = generate_demonstration("surface_wiping", "com", 3, kin=kin)
    c = generate_demonstration("surface_wiping", "com", 4, kin=kin)
    np.testing.assert_array_equal(a.states, b.states)
    np.testing.assert_array_equal(a.labels, b.labels)
    np.testing.assert_array_equal(a.image, b.image)
    assert a.scene == b.scene
    assert not np.allclose(a.states, c.states)


def test_human_variation_between_demonstrations(kin):
    cfg = GeneratorConfig(render_image=False)
    lengths = []
    for i in range(6):
        d = generate_demonstration("surface_wiping", "sim", 0, index=i, kin=kin, config=cfg)
        lengths.append([s.length for s in labels_to_segments(d.labels) if s.therblig is Therblig.USE][0])
    lengths = np.array(lengths, dtype=float)
    assert lengths.std() / lengths.mean() > 0.05  # segment durations vary by tens of percent


def test_scenarios(demos):
    for task, d in demos.items():
        n_task = len(d.meta["task_objects"])
        n_all = len(d.scene["objects"])
        if d.meta["scenario"] == "sim":
            assert n_all == n_task
        else:
            assert 3 <= n_all - n_task <= 6


def test_dataset_is_resumable_and_worker_independent(tmp_path, kin):
    cfg = GeneratorConfig(render_image=False)
    p1 = generate_dataset(["cup_pouring"], "sim", 2, 5, tmp_path / "a", workers=1, config=cfg)
    p2 = generate_dataset(["cup_pouring"], "sim", 2, 5, tmp_path / "b", workers=2, config=cfg)
    for a, b in zip(p1, p2):
        np.testing.assert_array_equal(Demonstration.load(a).states, Demonstration.load(b).states)
    before = [p.stat().st_mtime_ns for p in p1]
    generate_dataset(["cup_pouring"], "sim", 2, 5, tmp_path / "a", workers=1, config=cfg)
    assert [p.stat().st_mtime_ns for p in p1] == before  # finished files are not redone


def test_unknown_task_and_scenario_are_named():
    from tbbf_planner.errors import ValidationError

    with pytest.raises(ValidationError, match="unknown task 'juggling'"):
        generate_demonstration("juggling")
    with pytest.raises(ValidationError, match="scenario"):
        generate_demonstration("cup_pouring", "busy")


def _press_heights(d):
    """Per Use segment: the TCP height range (m) over the frames whose contact force is above 40 % of
    the segment's peak (the force relative to the segment's first frame, which holds the payload)."""
    out = []
    f = d.states[:, 20:23]
    for s in d.segments:
        if s.therblig is not Therblig.USE:
            continue
        fs = np.linalg.norm(f[s.start:s.stop] - f[s.start], axis=1)
        on = fs > 0.4 * fs.max()
        z = d.states[s.start:s.stop, 16][on]
        out.append(float(z.max() - z.min()))
    return out


def test_stiff_press_rests_on_the_surface_while_the_force_builds(demos):
    """A rubber stamp (``stiff``) meets its surface before its force builds: the hand hardly moves while it
    presses (the rubber compresses by a millimetre); a brick pressed into mortar moves centimetres."""
    stamping = _press_heights(demos["paper_stamping"])
    assert len(stamping) == 4 and max(stamping) < 0.004, stamping
    gluing = _press_heights(demos["bricks_gluing"])
    assert max(gluing) > 0.008, gluing  # its press (the other Use spreads mortar)
