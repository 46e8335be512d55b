"""trajectory.png: written, with the therblig colour key and the gripper events labelled."""

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import to_rgb

from tbbf_planner.robot import PandaKinematics
from tbbf_planner.therbligs import THERBLIG_COLORS, Segment, Therblig
from tbbf_planner.timing import plot_timed_trajectory
from tbbf_planner.timing.plots import _figure
from tbbf_planner.trajectory import GripperEvent, TimedTrajectory

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _traj() -> TimedTrajectory:
    m = 60
    t = np.linspace(0.0, 3.0, m)
    q = np.tile(np.linspace(-0.5, 0.5, m)[:, None], (1, 7))
    dq, ddq = np.gradient(q, t, axis=0), np.zeros_like(q)
    segs = (Segment(Therblig.TRANSPORT_EMPTY, 0, 20), Segment(Therblig.GRASP, 20, 30, "cup"),
            Segment(Therblig.TRANSPORT_LOADED, 30, 50, "cup"), Segment(Therblig.RELEASE, 50, 60, "cup"))
    segment = np.repeat(np.arange(4), [20, 10, 20, 10])
    events = (GripperEvent(float(t[29]), "close", "cup"), GripperEvent(float(t[59]), "open", "cup"))
    return TimedTrajectory(t, q, dq, ddq, segment, segs, events).validate()


def test_plot_has_therblig_key_and_event_labels():
    kin = PandaKinematics()
    fig = _figure(_traj(), limits=kin.limits, kin=kin, manipulability_threshold=0.01)
    try:
        (key,) = fig.legends
        labels = [x.get_text() for x in key.get_texts()]
        shown = sorted({Therblig.TRANSPORT_EMPTY, Therblig.GRASP, Therblig.TRANSPORT_LOADED, Therblig.RELEASE})
        assert labels == [f"{th.code}  {th.title}" for th in shown]
        assert [p.get_facecolor()[:3] for p in key.get_patches()] == \
            [to_rgb(THERBLIG_COLORS[th]) for th in shown]  # the bands' colours
        texts = [x.get_text().strip() for x in fig.axes[0].texts]
        assert texts == ["close cup", "open cup"]
    finally:
        plt.close(fig)


def test_plot_png_written(tmp_path):
    kin = PandaKinematics()
    out = plot_timed_trajectory(_traj(), tmp_path / "trajectory.png", limits=kin.limits, kin=kin)
    assert out.read_bytes()[:8] == PNG_MAGIC
