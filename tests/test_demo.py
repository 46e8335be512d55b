from dataclasses import replace

import numpy as np
import pytest

from tbbf_planner.demo import NUM_FEATURES, STATE_FEATURES, Demonstration
from tbbf_planner.errors import ValidationError
from tbbf_planner.geometry import poses_to_pos_rvec
from tbbf_planner.robot import PandaKinematics

_KIN = PandaKinematics()


def _states(t: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Physical states at times ``t``: a smooth joint motion about the nominal posture (speeds its
    derivative), the TCP pose its forward kinematics, a small noisy wrench."""
    amp, w, phase = np.full(7, 0.3), np.linspace(0.4, 1.0, 7), np.linspace(0.0, 2.0, 7)
    q = _KIN.q_nominal + amp * np.sin(w * t[:, None] + phase)
    dq = amp * w * np.cos(w * t[:, None] + phase)
    p, rvec = poses_to_pos_rvec(_KIN.fk_batch(q))
    return np.concatenate([q, dq, p, rvec, rng.normal(0.0, 2.0, (t.size, 3)), rng.normal(0.0, 0.1, (t.size, 3))],
                          axis=1)


def _demo(n=50, labels=True, image=True):
    rng = np.random.default_rng(0)
    t = np.arange(n) * 0.1
    return Demonstration(
        states=_states(t, rng),
        t=t,
        labels=np.repeat(np.arange(5), n // 5) if labels else None,
        image=rng.integers(0, 255, (24, 32, 3), dtype=np.uint8) if image else None,
        scene={"objects": []},
        meta={"task": "unit", "segments": []},
    )


def test_feature_names_are_the_26_of_the_design():
    assert NUM_FEATURES == 26 and len(set(STATE_FEATURES)) == 26
    assert STATE_FEATURES[:2] == ("q_1", "q_2") and STATE_FEATURES[14] == "p_WE_x"
    assert STATE_FEATURES[20] == "force_E_x" and STATE_FEATURES[-1] == "torque_E_z"


def test_npz_round_trip_is_exact(tmp_path):
    d = _demo()
    path = d.save(tmp_path / "d.npz")
    e = Demonstration.load(path)
    np.testing.assert_array_equal(e.states, d.states)
    np.testing.assert_array_equal(e.t, d.t)
    np.testing.assert_array_equal(e.labels, d.labels)
    np.testing.assert_array_equal(e.image, d.image)
    assert e.scene == d.scene and e.meta == d.meta


def test_save_never_overwrites_unless_asked(tmp_path):
    d = _demo()
    d.save(tmp_path / "d.npz")
    with pytest.raises(ValidationError, match="overwrite"):
        d.save(tmp_path / "d.npz")
    d.save(tmp_path / "d.npz", overwrite=True)
    assert [p.name for p in tmp_path.iterdir()] == ["d.npz"]  # no temporary files left behind


def test_csv_round_trip(tmp_path):
    d = _demo(image=False)
    e = Demonstration.load(d.to_csv(tmp_path / "d.csv"))
    np.testing.assert_allclose(e.states, d.states, rtol=0, atol=0)
    np.testing.assert_allclose(e.t, d.t)
    np.testing.assert_array_equal(e.labels, d.labels)


def test_csv_errors_name_column_and_frame(tmp_path):
    d = _demo(image=False)
    p = d.to_csv(tmp_path / "d.csv")
    text = p.read_text().splitlines()
    cells = text[3].split(",")
    cells[5] = "oops"
    text[3] = ",".join(cells)
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(text))
    with pytest.raises(ValidationError) as exc:
        Demonstration.load(bad)
    msg = str(exc.value)
    assert "bad.csv" in msg and STATE_FEATURES[4] in msg and "frame 2" in msg
    missing = tmp_path / "missing.csv"
    missing.write_text("t,q_1\n0,0\n")
    with pytest.raises(ValidationError, match="missing column"):
        Demonstration.load(missing)


@pytest.mark.parametrize(
    "mutate, field, frame",
    [
        (lambda d: d.states.__setitem__((7, 3), np.nan), "states[q_4]", 7),
        (lambda d: d.states.__setitem__((9, 21), np.inf), "states[force_E_y]", 9),
        (lambda d: d.t.__setitem__(12, d.t[11]), "t", 12),
        (lambda d: d.labels.__setitem__(4, 7), "labels", 4),
        (lambda d: d.labels.__setitem__(5, -1), "labels", 5),
    ],
)
def test_validation_names_field_and_frame(mutate, field, frame):
    d = _demo()
    mutate(d)
    with pytest.raises(ValidationError) as exc:
        d.validate()
    assert exc.value.field == field and exc.value.frame == frame


def test_wrong_shapes_are_rejected(tmp_path):
    d = _demo()
    with pytest.raises(ValidationError, match=r"\(n, 26\)"):
        Demonstration(states=np.zeros((10, 25)), t=np.arange(10.0)).validate()
    with pytest.raises(ValidationError, match="field 't'"):
        Demonstration(states=d.states, t=d.t[:-1]).validate()
    with pytest.raises(ValidationError, match="field 'image'"):
        Demonstration(states=d.states, t=d.t, image=np.zeros((4, 4), np.uint8)).validate()
    np.savez(tmp_path / "x.npz", states=d.states)
    with pytest.raises(ValidationError, match="missing array 't'"):
        Demonstration.load(tmp_path / "x.npz")
    with pytest.raises(ValidationError, match="no such file"):
        Demonstration.load(tmp_path / "nope.npz")


# ------------------------------------------------------------------------------- physical sense
def _with(d: Demonstration, **arrays) -> Demonstration:
    return replace(d, **arrays)


def _write_npz(path, d: Demonstration):
    """A demonstration file as a user's tool writes it (without this library's checks)."""
    np.savez(path, states=d.states, t=d.t, **({} if d.labels is None else {"labels": d.labels}))
    return path


def test_a_time_jump_is_named_with_the_frame(tmp_path):
    d = _demo()
    t = d.t.copy()
    t[30:] += 1e6
    with pytest.raises(ValidationError) as exc:
        _with(d, t=t).validate()
    assert exc.value.field == "t" and exc.value.frame == 30 and "uniform" in exc.value.expected
    path = _write_npz(tmp_path / "jump.npz", _with(d, t=t))
    with pytest.raises(ValidationError) as exc:
        Demonstration.load(path)
    assert exc.value.file == str(path) and exc.value.field == "t" and exc.value.frame == 30


@pytest.mark.parametrize("make_t, frame", [
    (lambda n: np.concatenate([np.arange(30) * 0.1, 2.9 + np.arange(1, n - 29) * 0.05]), 30),  # rate change
    (lambda n: np.delete(np.arange(n + 1) * 0.1, 17), 17),  # a dropped frame
    (lambda n: np.arange(n) * 100.0, 1),  # time in milliseconds
])
def test_non_uniform_or_implausible_time_is_named(make_t, frame):
    d = _demo()
    with pytest.raises(ValidationError) as exc:
        _with(d, t=make_t(d.n_frames)).validate()
    assert exc.value.field == "t" and exc.value.frame == frame and exc.value.expected


@pytest.mark.parametrize("col, value, field", [
    (2, 5.0, "states[q_3]"),  # q_3 at 5 rad: the Panda's joint 3 stops at 2.90 rad
    (3, 0.5, "states[q_4]"),  # joint 4 is never positive
    (8, 6.0, "states[dq_2]"),  # 6 rad/s: the datasheet allows 2.175
    (22, 9810.0, "states[force_E_z]"),  # a payload's weight in mN
])
def test_states_outside_the_robot_range_are_named(tmp_path, col, value, field):
    d = _demo(image=False)
    s = d.states.copy()
    s[20, col] = value
    with pytest.raises(ValidationError) as exc:
        _with(d, states=s).validate()
    assert exc.value.field == field and exc.value.frame == 20 and "within" in exc.value.expected
    path = _write_npz(tmp_path / "range.npz", _with(d, states=s))
    with pytest.raises(ValidationError, match=r"range\.npz.*" + field.replace("[", r"\[").replace("]", r"\]")):
        Demonstration.load(path)


def _write_csv(path, d: Demonstration):
    np.savetxt(path, np.column_stack([d.t, d.states]), delimiter=",", header=",".join(("t",) + STATE_FEATURES),
               comments="")
    return path


def _shifted(cols, by, frames=slice(10, None)):
    def f(s):
        s[frames, cols] += by
    return f


@pytest.mark.parametrize("mutate, field, frame", [
    (_shifted(14, 0.02), "states[p_WE_x]", 10),  # TCP 2 cm away from FK(q)
    (_shifted(19, 0.1), "states[rvec_WE_x]", 10),  # TCP turned by 0.1 rad
    (lambda s: s.__setitem__((slice(None), slice(7, 14)), np.degrees(s[:, 7:14])), "states[dq_1]", 0),  # deg/s
    (lambda s: s.__setitem__((slice(None), slice(7, 14)), 0.5 * s[:, 7:14]), "states[dq_2]", 1),  # half scale
    (lambda s: s.__setitem__((slice(None), slice(7, 14)), 0.0), "states[dq_1]", 1),  # speeds not recorded
    (lambda s: s.__setitem__((slice(None), slice(7, 14)), s[:, 7:14][:, ::-1]), "states[dq_1]", 1),  # reversed
])
def test_inconsistent_states_are_named(tmp_path, mutate, field, frame):
    d = _demo()
    s = d.states.copy()
    mutate(s)
    bad = _with(d, states=s)
    with pytest.raises(ValidationError) as exc:
        bad.validate().check_consistency(_KIN)
    assert exc.value.field == field and exc.value.frame == frame and exc.value.expected
    path = _write_npz(tmp_path / "inconsistent.npz", bad)
    with pytest.raises(ValidationError, match="inconsistent.npz"):
        Demonstration.load(path)
    with pytest.raises(ValidationError, match="inconsistent.csv"):
        Demonstration.load(_write_csv(tmp_path / "inconsistent.csv", bad))


def test_another_uniform_rate_is_resampled_on_load(tmp_path, caplog):
    d = _demo(n=100)
    t100 = np.arange(991) * 0.01  # the same 9.9 s recorded at 100 Hz
    fast = Demonstration(states=_states(t100, np.random.default_rng(1)), t=t100,
                         labels=np.repeat(np.arange(5), 200)[:991], meta={"user": "kept"})
    path = fast.to_csv(tmp_path / "fast.csv")
    before = path.read_bytes()
    with caplog.at_level("WARNING", logger="tbbf_planner.demo"):
        e = Demonstration.load(path)
    assert path.read_bytes() == before  # the file is never changed
    assert "100 Hz" in caplog.text and "10 Hz" in caplog.text and "fast.csv" in caplog.text
    assert e.n_frames == 100 and e.source == str(path)
    np.testing.assert_allclose(e.t, d.t, atol=1e-12)
    np.testing.assert_allclose(e.q, d.q, atol=1e-9)
    np.testing.assert_allclose(e.dq, d.dq, atol=1e-9)
    np.testing.assert_allclose(e.p_WE, d.p_WE, atol=1e-9)
    np.testing.assert_array_equal(e.labels, np.repeat(np.arange(5), 200)[::10])  # the nearest frame's label
    e.check_consistency(_KIN)
    f = Demonstration.load(fast.save(tmp_path / "fast.npz"))
    np.testing.assert_array_equal(f.states, e.states)
    assert f.meta["user"] == "kept" and f.meta["resampled_from"] == {"rate_hz": pytest.approx(100.0), "n_frames": 991}
    # a 10-Hz file loads unchanged, without a log line
    caplog.clear()
    with caplog.at_level("WARNING", logger="tbbf_planner.demo"):
        same = Demonstration.load(d.save(tmp_path / "d.npz"))
    assert "resampled" not in caplog.text and "resampled_from" not in same.meta
    np.testing.assert_array_equal(same.states, d.states)


def test_resampling_keeps_segment_bindings():
    d = _demo(n=100)
    meta = {"segments": [{"therblig": "R", "start": 0, "stop": 20, "object": None},
                         {"therblig": "TE", "start": 20, "stop": 100, "object": "cup"}]}
    d = replace(d, labels=np.repeat([0, 1], [20, 80]), meta=meta)
    fast = d.resampled(40.0)
    assert fast.n_frames == 397
    assert [(s["start"], s["stop"]) for s in fast.meta["segments"]] == [(0, 79), (79, 397)]
    assert [s.obj for s in fast.segments] == [None, "cup"] and fast.segments[1].start == 79
    back = fast.resampled(10.0)
    np.testing.assert_array_equal(back.labels, d.labels)
    np.testing.assert_allclose(back.states, d.states, atol=1e-6)
