"""The HTML replay in a real browser (Chromium driven by playwright): it loads offline, draws the robot,
the table and the block where the default camera frames them, and plays.

Skips only when no browser can be had: playwright is not installed, or no Chromium executable is found
(``TBBF_BROWSER``, else ``chromium``/``chromium-browser``/``google-chrome`` on the PATH). ``make test``'s
setup (``tools/setup_env.sh``) installs both. About 20-30 s: a 5-s pick-and-place, then the page.
"""

from __future__ import annotations

import io
import os
import shutil

import numpy as np
import pytest

pytest.importorskip("pydrake")
pytest.importorskip("pinocchio")

W, H = 480, 360
ROBOT, TABLE, BLOCK = "/drake/visualizer/panda", "/drake/visualizer/table_visual", "/drake/visualizer/object_block"


def _browser() -> str | None:
    exe = os.environ.get("TBBF_BROWSER")
    if exe:
        return exe
    for name in ("chromium", "chromium-browser", "google-chrome"):
        found = shutil.which(name)
        if found:
            return found
    return None


@pytest.fixture(scope="module")
def replay(tmp_path_factory):
    from tbbf_planner.sim import ReplayConfig, SimConfig, pick_place_example, simulate

    ex = pick_place_example(move_time=0.6, hold_time=0.6)
    out = tmp_path_factory.mktemp("replay") / "replay.html"
    calls: list[tuple[float, float]] = []
    r = simulate(ex.scene, ex.traj, config=SimConfig(settle_time=0.1, replay=ReplayConfig(fps=10.0)), html=out,
                 progress=lambda done, total: calls.append((done, total)))
    assert r.html == str(out)
    return out, ex, calls


@pytest.fixture(scope="module")
def page(replay):
    """The replay open in Chromium, every request that is not the file itself refused (and recorded)."""
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install playwright)")
    exe = _browser()
    if exe is None:
        pytest.skip("no Chromium executable (set TBBF_BROWSER, or apt-get install chromium)")
    html, _, _ = replay
    refused: list[str] = []
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=exe,
                                     args=["--no-sandbox", "--use-gl=swiftshader", "--enable-unsafe-swiftshader"])
        pg = browser.new_page(viewport={"width": W, "height": H})

        def route(r):
            if r.request.url.startswith(("file:", "data:", "blob:")):
                r.continue_()
            else:
                refused.append(r.request.url)
                r.abort()

        pg.route("**/*", route)
        pg.goto(html.as_uri())
        pg.wait_for_function("() => window.viewer && viewer.animator && viewer.animator.duration > 0",
                             timeout=30_000)
        pg.refused = refused
        yield pg
        browser.close()


def _set(pg, path: str, prop: str, value) -> None:
    pg.evaluate("([p, k, v]) => viewer.handle_command({type: 'set_property', path: p, property: k, value: v})",
                [path, prop, value])


def _shot(pg) -> np.ndarray:
    from PIL import Image

    pg.wait_for_timeout(250)
    return np.asarray(Image.open(io.BytesIO(pg.screenshot())).convert("RGB"), dtype=np.int16)


def _mask_of(pg, path: str, full: np.ndarray) -> np.ndarray:
    """Pixels that change when ``path`` is hidden: where it is drawn."""
    _set(pg, path, "visible", False)
    without = _shot(pg)
    _set(pg, path, "visible", True)
    return np.abs(full - without).sum(axis=2) > 30


def _seek(pg, t: float) -> None:
    pg.evaluate("(t) => { viewer.animator.pause(); viewer.animator.seek(t); }", t)


def test_simulation_reports_its_progress(replay):
    """simulate(progress=...) is called as simulated time advances, up to the whole run (no browser)."""
    _, ex, calls = replay
    done = np.array([c[0] for c in calls])
    total = {c[1] for c in calls}
    assert len(done) > 10 and len(total) == 1
    (total,) = total
    assert total == pytest.approx(float(ex.traj.duration) + 0.1, abs=0.02)
    assert done[0] == 0.0 and np.all(np.diff(done) > 0) and done[-1] == pytest.approx(total)


def test_replay_loads_offline_and_plays(page):
    # it started on its own: by now its clock has moved (or the 5-s run already ended)
    assert page.evaluate("() => viewer.animator.time") > 0.0
    page.evaluate("() => { viewer.animator.seek(0); viewer.animator.play(); }")
    t0 = page.evaluate("() => viewer.animator.time")
    page.wait_for_timeout(800)
    t1 = page.evaluate("() => viewer.animator.time")
    assert t1 > t0 + 0.2, (t0, t1)
    assert page.refused == [], f"the replay asked the network for {page.refused[:3]}"


def test_robot_table_and_block_drawn_and_framed(page, replay):
    # a flat magenta background and no grid or axes: every other pixel is drawn geometry
    for side in ("top_color", "bottom_color"):
        _set(page, "/Background", side, [1.0, 0.0, 1.0])
    _set(page, "/Grid", "visible", False)
    _set(page, "/Axes", "visible", False)
    _seek(page, 0.2)
    full = _shot(page)
    background = (full[..., 0] > 200) & (full[..., 1] < 60) & (full[..., 2] > 200)
    assert background.mean() < 0.8, "the canvas is (nearly) all background"
    robot, table, block = (_mask_of(page, p, full) for p in (ROBOT, TABLE, BLOCK))
    assert robot.mean() > 0.02, f"robot covers {robot.mean():.3%} of the view"
    assert table.mean() > 0.15, f"table covers {table.mean():.3%} of the view"
    assert block.sum() > 50, f"block covers {block.sum()} pixels"
    # the block is drawn in its colour (0.9, 0.3, 0.2), lit
    r, g, b = (full[..., k][block] for k in range(3))
    assert np.mean((r > g + 60) & (r > b + 60)) > 0.5
    # framing: robot and table together span most of the view, the robot near the middle
    ys, xs = np.nonzero(robot | table)
    assert xs.max() - xs.min() > 0.55 * W and ys.max() - ys.min() > 0.6 * H, (xs.min(), xs.max(), ys.min(), ys.max())
    ry, rx = np.nonzero(robot)
    assert 0.25 * W < rx.mean() < 0.75 * W and 0.1 * H < ry.mean() < 0.75 * H


def test_animation_moves_the_robot(page, replay):
    _, ex, _ = replay
    _seek(page, 0.2)
    a = _shot(page)
    _seek(page, float(ex.traj.t[-1]) * 0.6)
    b = _shot(page)
    changed = np.abs(a - b).sum(axis=2) > 30
    assert changed.mean() > 0.005, f"{changed.mean():.3%} of the pixels changed between t = 0.2 s and later"
