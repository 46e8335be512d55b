"""The second renderer, Drake's RenderEngineVtk: the same scene as the ray caster's, seen alike (masks,
depth) but drawn by another engine; deterministic; named errors."""

import numpy as np
import pytest

from tbbf_planner.errors import ModelError, ValidationError

pytest.importorskip("pydrake")


@pytest.fixture(scope="module")
def shots():
    from tbbf_planner.data.generator import generate_demonstration
    from tbbf_planner.data.render import render
    from tbbf_planner.data.render_drake import render_drake

    scene = generate_demonstration("paper_stamping", "com", 0).scene_obj()
    try:
        drake = render_drake(scene)
    except ModelError as exc:  # no EGL on this machine
        pytest.skip(str(exc))
    return scene, render(scene), drake


def test_drake_sees_the_scene_the_ray_caster_draws(shots):
    scene, ray, drake = shots
    assert drake.rgb.shape == ray.rgb.shape and drake.rgb.dtype == np.uint8
    for o in scene.objects:
        a, b = ray.masks[o.name], drake.masks[o.name]
        assert b.any(), o.name
        iou = (a & b).sum() / (a | b).sum()
        assert iou > 0.9, (o.name, iou)
        if o.spec.shape == "box":
            assert drake.top_masks[o.name].sum() > 0.3 * b.sum(), o.name  # a box seen from above: its top
    fin = np.isfinite(ray.depth) & np.isfinite(drake.depth)
    assert fin.mean() > 0.95 and np.median(np.abs(ray.depth[fin] - drake.depth[fin])) < 0.003
    # another engine: not the same pixels
    assert np.abs(ray.rgb.astype(float) - drake.rgb.astype(float)).mean() > 5.0


def test_drake_renders_are_reproducible(shots):
    from tbbf_planner.data.render_drake import render_drake

    scene, _, drake = shots
    again = render_drake(scene)
    assert np.array_equal(again.rgb, drake.rgb) and np.array_equal(again.labels, drake.labels)
    a = render_drake(scene, rng=np.random.default_rng(3))
    b = render_drake(scene, rng=np.random.default_rng(3))
    assert np.array_equal(a.rgb, b.rgb)


def test_a_new_scene_image_by_either_renderer(shots):
    from tbbf_planner.perception.scene_image import render_new_scene, render_with

    scene, _, _ = shots
    img = render_new_scene(scene, np.random.default_rng(1), renderer="drake")
    assert img.meta["renderer"] == "drake" and img.depth is not None and img.true_scene == scene.to_dict()
    with pytest.raises(ValidationError) as ei:
        render_with("blender", scene)
    assert ei.value.field == "renderer"


def test_torch_compiles_after_a_render():
    """A render, then torch's first optimiser (which imports torch._dynamo and with it Triton, where the
    CUDA build of torch installed it), in one process: no crash (Triton's LLVM loaded after Mesa's crashed
    the process). Run in a subprocess so a crash fails this test, not the session."""
    import subprocess
    import sys

    code = ("from tbbf_planner.data.generator import generate_demonstration\n"
            "from tbbf_planner.data.render_drake import render_drake\n"
            "render_drake(generate_demonstration('paper_stamping', 'sim', 0).scene_obj())\n"
            "import torch\n"
            "torch.optim.Adam(torch.nn.Linear(2, 1).parameters())\n"
            "print('ok')\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0 and r.stdout.strip().endswith("ok"), (r.returncode, r.stderr[-2000:])


def test_drake_pixels_are_centred_as_the_camera_model_says(shots):
    """Drake puts a pixel's centre at (u + 0.5, v + 0.5), the project's camera model at (u, v): the
    renderer shifts its principal point by half a pixel, so a top face's mask lies where the ray caster
    (which casts through the model's pixel centres) has it, to well under a pixel (0.55 px off unshifted:
    1.3 mm on the table)."""
    scene, ray, drake = shots
    for o in scene.objects:
        a, b = ray.top_masks[o.name], drake.top_masks[o.name]
        if o.spec.shape != "box" or a.sum() < 200:
            continue
        (va, ua), (vb, ub) = (np.nonzero(m) for m in (a, b))
        assert abs(ua.mean() - ub.mean()) < 0.25 and abs(va.mean() - vb.mean()) < 0.25, o.name


def test_the_default_renderer_is_drake_with_the_arm_in_the_demonstration_image():
    from tbbf_planner.data.generator import generate_demonstration
    from tbbf_planner.data.render_drake import DEFAULT_RENDERER, RENDERERS

    assert DEFAULT_RENDERER in RENDERERS
    demo = generate_demonstration("paper_stamping", "sim", 71_901)
    assert demo.meta["image_renderer"] == DEFAULT_RENDERER
    if DEFAULT_RENDERER == "drake":  # the arm stands at the demonstration's first state
        assert np.allclose(demo.meta["image_robot_q"], demo.states[0, :7])
    else:
        assert "image_robot_q" not in demo.meta
