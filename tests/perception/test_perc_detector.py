"""The trained detector's parts: the dataset writer's labels against the renderer's masks, the rule that keeps
the novel tasks' objects out of training, the YOLO backend with the shipped weights, and its named errors."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from tbbf_planner.errors import ModelError, ValidationError
from tbbf_planner.perception import detector_data as dd


def _raster(line: str, width: int, height: int) -> np.ndarray:
    import cv2

    vals = [float(v) for v in line.split()]
    assert vals[0] == 0.0  # the one class
    xy = np.array(vals[1:]).reshape(-1, 2) * [width, height]
    img = np.zeros((height, width), np.uint8)
    cv2.fillPoly(img, [np.round(xy).astype(np.int32)], 1)
    return img > 0


def _iou(a, b):
    return (a & b).sum() / max((a | b).sum(), 1)


def test_labels_match_the_renderer_masks(demo_scene):
    from tbbf_planner.data.render import render

    shot = render(demo_scene, rng=np.random.default_rng(3))
    h, w = shot.labels.shape
    lines = dd.label_lines(shot.masks, w, h)
    big = [n for n, m in shot.masks.items() if m.sum() >= dd.MIN_AREA_PX]
    assert len(lines) == len(big) == len(demo_scene.objects)
    for name, line in zip(big, lines):
        r = _raster(line, w, h)
        assert _iou(r, shot.masks[name]) > 0.93, name
        assert _iou(r, shot.masks[name]) == max(_iou(r, m) for m in shot.masks.values())


def test_a_mask_split_in_two_is_one_polygon_covering_both():
    m = np.zeros((120, 160), bool)
    m[20:60, 10:50] = True
    m[70:110, 100:150] = True  # a second piece (an occluder cut the object)
    (line,) = dd.label_lines({"o": m}, 160, 120)
    r = _raster(line, 160, 120)
    assert r[40, 30] and r[90, 125]
    assert _iou(r, m) > 0.9


def test_write_dataset_layout(tmp_path):
    s = dd.write_dataset(tmp_path, 3, seed=5, val_fraction=0.34)
    assert s["images_instances"]["train"][0] == 2 and s["images_instances"]["val"][0] == 1
    yaml = (tmp_path / "data.yaml").read_text()
    assert "train: images/train" in yaml and "0: object" in yaml
    for split in ("train", "val"):
        imgs = sorted((tmp_path / "images" / split).glob("*.png"))
        labels = sorted((tmp_path / "labels" / split).glob("*.txt"))
        assert [p.stem for p in imgs] == [p.stem for p in labels]
    assert json.loads((tmp_path / "summary.json").read_text())["seed"] == 5
    with pytest.raises(ValidationError, match="--scenes"):
        dd.write_dataset(tmp_path, 1, seed=0)


def test_novel_task_objects_are_excluded():
    from tbbf_planner.data.tasks import NOVEL_TASKS, get_task

    for t in NOVEL_TASKS:
        for o in get_task(t).objects:
            size = tuple(o["size"])
            assert dd.is_novel_shape(o["shape"], size), o["name"]
            assert dd.is_novel_shape(o["shape"], tuple(v * 1.1 for v in size)), o["name"]
            if o["shape"] == "box":  # the same box turned a quarter turn
                assert dd.is_novel_shape("box", (size[1], size[0], size[2])), o["name"]
    assert not dd.is_novel_shape("box", (0.09 * 1.2, 0.07, 0.06))  # 20 % longer than the foam block
    assert not dd.is_novel_shape("cylinder", (0.025, 0.08 * 0.8))  # the stamp, 20 % shorter
    assert "red_mug" not in {d.name for d in dd.clutter_pool()}  # its body is the spoon task's mug's size
    for i in range(40):
        scene, *_ = dd.random_scene(np.random.default_rng(i))
        for o in scene.objects:
            for shape, size, *_ in o.spec.primitives():
                assert not dd.is_novel_shape(shape, size), (i, o.name)


def test_yolo_module_and_cli_option_are_light():
    code = ("import sys, argparse\nimport tbbf_planner.perception.yolo, tbbf_planner.perception.backends\n"
            "import tbbf_planner.perception.cli as c\nsub = argparse.ArgumentParser().add_subparsers()\n"
            "c.register(sub)\na = sub.choices['register'].parse_args(['d.npz', 'n.npz', '-o', 'o', '--masks', 'yolo'])\n"
            "assert a.masks == 'yolo'\n"
            "print(sorted({m.split('.')[0] for m in sys.modules} & {'torch', 'ultralytics', 'cv2'}))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == "[]"


def test_unknown_backend_and_missing_weights_are_named(demo_view, tmp_path):
    from tbbf_planner.perception.backends import make_backend
    from tbbf_planner.perception.yolo import YoloBackend, load_model

    with pytest.raises(ValidationError, match="masks"):
        make_backend("sam")
    missing = tmp_path / "nothing.pt"
    with pytest.raises(ModelError, match="nothing.pt"):
        load_model(missing)
    with pytest.raises(ModelError, match="weights"):
        YoloBackend(weights=missing).segment(demo_view[0])
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ModelError, match="cannot load"):
        load_model(bad)


def _shipped():
    from tbbf_planner.perception.yolo import DEFAULT_WEIGHTS

    if not DEFAULT_WEIGHTS.is_file():
        pytest.skip(f"no shipped weights at {DEFAULT_WEIGHTS} (python -m tbbf_planner.perception.detector_train)")


@pytest.mark.parametrize("task", ["paper_stamping", "foam_block_flipping"])
def test_shipped_weights_find_a_novel_task_s_objects(task, make_view):
    """A novel task's layout (objects never trained on), rendered as a new scene: each task object is one
    candidate whose mask and footprint match it."""
    _shipped()
    from tbbf_planner.data.layouts import sample_layout
    from tbbf_planner.data.tasks import get_task, task_objects
    from tbbf_planner.perception.yolo import YoloBackend

    scene = sample_layout(task_objects(get_task(task)), "sim", np.random.default_rng(np.random.SeedSequence([77, 1])))
    view, shot = make_view(scene, 21, new_light=True)
    seg = YoloBackend().segment(view)
    assert seg.backend == "yolo"
    for obj in scene.objects:
        truth = shot.masks[obj.name]
        c = max(seg.candidates, key=lambda c: (c.mask & truth).sum())
        assert _iou(c.mask, truth) > 0.6, obj.name
        assert math.hypot(c.footprint.x - obj.x, c.footprint.y - obj.y) < 0.006, obj.name
        assert abs(c.height - obj.spec.height) < 0.004, obj.name


def _with_instances(backend, masks, conf):
    backend.instance_masks = lambda rgb: (np.asarray(masks, bool).reshape(-1, *rgb.shape[:2]), np.asarray(conf, float))
    return backend


def test_instances_give_candidates_with_depth_geometry(demo_scene, demo_view, yaw_err):
    """The renderer's masks, shrunk by 2 px as a coarse network mask is, stand in for the network: each
    becomes one candidate whose footprint and height come from depth (the classical fit)."""
    import cv2

    from tbbf_planner.perception.yolo import YoloBackend

    view, shot = demo_view
    names = [o.name for o in demo_scene.objects]
    masks = [cv2.erode(shot.masks[n].astype(np.uint8), np.ones((5, 5), np.uint8)) > 0 for n in names]
    seg = _with_instances(YoloBackend(), masks, [0.9, 0.8, 0.7]).segment(view)
    assert len(seg.candidates) == len(names)
    for obj in demo_scene.objects:
        c = max(seg.candidates, key=lambda c: (c.mask & shot.masks[obj.name]).sum())
        assert _iou(c.mask, shot.masks[obj.name]) > 0.8, obj.name
        assert math.hypot(c.footprint.x - obj.x, c.footprint.y - obj.y) < 0.003, obj.name
        assert abs(c.height - obj.spec.height) < 0.003, obj.name
        if obj.spec.shape == "box":
            assert math.degrees(yaw_err(c.footprint.yaw, obj.yaw)) < 2.0, obj.name


def test_classical_fill_offers_what_the_network_missed(demo_view):
    from tbbf_planner.perception.segment import ClassicalBackend
    from tbbf_planner.perception.yolo import YoloBackend

    view, _ = demo_view
    none = np.zeros((0, *view.rgb.shape[:2]), bool)
    assert _with_instances(YoloBackend(), none, []).segment(view).candidates == []
    filled = _with_instances(YoloBackend(classical_fill=True), none, []).segment(view).candidates
    classical = ClassicalBackend().segment(view).candidates
    assert len(filled) == len(classical) > 0
    for a, b in zip(filled, classical):
        assert np.array_equal(a.mask, b.mask) and a.footprint.to_dict() == b.footprint.to_dict()


def test_grow_extends_an_instance_only_over_a_component_it_alone_holds():
    from tbbf_planner.perception.yolo import _grow

    comps = np.zeros((20, 40), np.int32)
    comps[2:8, 2:30] = 1  # a long object the network covers in part
    comps[10:18, 2:38] = 2  # two touching objects, one component
    labels = np.zeros_like(comps)
    labels[2:8, 2:12] = 1
    labels[10:18, 2:15] = 2
    labels[10:18, 22:38] = 3
    out = _grow(labels.copy(), comps)
    assert (out[comps == 1] == 1).all()
    assert np.array_equal(out[comps == 2], labels[comps == 2])  # shared: nobody grows into the gap
