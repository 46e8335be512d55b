import subprocess
import sys
import time

import numpy as np

from tbbf_planner.cli import main
from tbbf_planner.demo import Demonstration


def test_help_is_fast_and_light():
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-m", "tbbf_planner", "--help"], capture_output=True, text=True, check=True)
    assert "data" in out.stdout and "plot" in out.stdout
    assert time.perf_counter() - t0 < 5.0  # generous for CI; the real figure is ~0.1 s
    probe = subprocess.run([sys.executable, "-c", "import sys, tbbf_planner.cli, tbbf_planner.demo, "
                            "tbbf_planner.robot, tbbf_planner.scene; "
                            "print(','.join(m for m in ('pydrake', 'pinocchio', 'torch', 'cv2', 'ultralytics') "
                            "if m in sys.modules))"], capture_output=True, text=True, check=True)
    assert probe.stdout.strip() == ""


def test_generate_plot_inspect(tmp_path, capsys):
    out = tmp_path / "data"
    assert main(["data", "generate", "--task", "cup_pouring", "--scenario", "com", "--n", "1", "--seed", "2",
                 "--out", str(out), "--workers", "1"]) == 0
    files = sorted(out.glob("*.npz"))
    assert len(files) == 1
    demo = Demonstration.load(files[0])
    assert demo.meta["task"] == "cup_pouring" and demo.meta["scenario"] == "com"
    png = tmp_path / "demo.png"
    assert main(["plot", "demo", str(files[0]), "-o", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["inspect", str(files[0])]) == 0
    text = capsys.readouterr().out
    assert "therblig segments" in text and "cup" in text
    # the segmentation training set's option: grasped objects' masses drawn per demonstration
    heavy = tmp_path / "heavy"
    assert main(["data", "generate", "--task", "cup_pouring", "--scenario", "com", "--n", "1", "--seed", "2",
                 "--out", str(heavy), "--workers", "1", "--no-image", "--payload-mass-range", "0.9", "1.0"]) == 0
    m = {o.spec.name: o.spec.mass for o in Demonstration.load(next(heavy.glob("*.npz"))).scene_obj().objects}
    assert 0.9 <= m["cup"] <= 1.0


def test_bad_input_is_one_line_error(tmp_path, capsys):
    assert main(["data", "generate", "--task", "juggling", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "unknown task 'juggling'" in err and "Traceback" not in err
    bad = tmp_path / "bad.npz"
    np.savez(bad, states=np.zeros((3, 5)), t=np.arange(3.0))
    assert main(["inspect", str(bad)]) == 2
    assert "states" in capsys.readouterr().err


def test_progress_bars_only_on_a_terminal_and_not_when_quiet():
    import io

    from rich.console import Console

    from tbbf_planner.progress import bars_wanted, progress_bar

    class Tty(io.StringIO):
        def isatty(self):
            return True

    assert bars_wanted(stream=Tty()) and not bars_wanted(stream=io.StringIO())
    assert not bars_wanted(quiet=True, stream=Tty()) and not bars_wanted(json=True, stream=Tty())
    with progress_bar("simulating", enabled=False) as cb:
        assert cb is None
    buf = io.StringIO()
    with progress_bar("simulating", enabled=True, unit="s", console=Console(file=buf, force_terminal=True, width=100),
                      waiting="solving ...") as cb:
        for k in range(5):
            cb(k * 1.5, 6.0)
    text = buf.getvalue()
    assert "simulating" in text and "6.0/6.0 s" in text


def test_solve_json_prints_no_bar(tmp_path, capsys):
    """--json: stdout is the JSON document alone (no bar, no verdict line), even for a bad problem."""
    bad = tmp_path / "p.yaml"
    bad.write_text("demo: [1, 2\n")
    assert main(["solve", str(bad), "-o", str(tmp_path / "out"), "--json"]) == 2
    out = capsys.readouterr()
    assert out.out == "" and "p.yaml" in out.err
