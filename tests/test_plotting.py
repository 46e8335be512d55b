"""tcp_paths.png: written, with the objects that moved between the two scenes marked on the new one."""

import matplotlib.pyplot as plt
import numpy as np

from tbbf_planner.plotting import _tcp_figure, moved_objects, plot_tcp_paths
from tbbf_planner.scene import ObjectSpec, Scene, SceneObject

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
CUP = ObjectSpec("cup", "cylinder", (0.045, 0.10), 0.2, texture="motorcycle", category="container")
TRAY = ObjectSpec("tray", "box", (0.30, 0.20, 0.02), 0.5, texture="paper", category="surface")


def _scenes():
    demo = Scene(objects=(SceneObject(CUP, 0.45, 0.10, 0.0), SceneObject(TRAY, 0.55, -0.15, 0.0)))
    return demo, demo.with_object_pose("cup", 0.40, 0.20, 0.3)


def _path():
    return np.column_stack([np.linspace(0.3, 0.6, 20), np.linspace(-0.2, 0.2, 20), np.full(20, 0.2)])


def test_moved_objects_are_those_whose_pose_changed():
    demo, new = _scenes()
    assert [(o.name, n.name) for o, n in moved_objects(demo, new)] == [("cup", "cup")]
    assert moved_objects(demo, demo) == []


def test_plot_tcp_paths_marks_the_moved_object(tmp_path):
    demo, new = _scenes()
    fig = _tcp_figure(demo, None, _path(), new, None, _path())
    try:
        texts = [t.get_text().strip() for t in fig.axes[1].texts]
        assert "cup (moved)" in texts and not any("tray" in t for t in texts)
        assert len(fig.axes[0].texts) == 0  # the demonstration side is left as it was
    finally:
        plt.close(fig)
    out = plot_tcp_paths(demo, None, _path(), new, None, _path(), tmp_path / "tcp_paths.png")
    assert out.read_bytes()[:8] == PNG_MAGIC
