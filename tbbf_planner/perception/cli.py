"""The perception verbs of ``tbbf``: ``register`` and ``render-new-scene`` (registered by
:mod:`tbbf_planner.cli`). Light: nothing heavy is imported until a verb runs."""

from __future__ import annotations

from pathlib import Path

__all__ = ["register"]


def cmd_register(args) -> int:
    from rich.console import Console

    from tbbf_planner.demo import Demonstration
    from tbbf_planner.perception.api import demo_camera, register_demonstration, write_registration
    from tbbf_planner.perception.scene_image import SceneImage

    demo = Demonstration.load(args.demo)
    cam, _ = demo_camera(demo)
    new = SceneImage.load(args.new_image, camera=cam)
    from tbbf_planner.perception.backends import make_backend

    backend = None if args.masks == "classical" else make_backend(args.masks)  # None: RGB-only without depth
    reg = register_demonstration(demo, new, backend=backend,
                                 corrector=None if args.corrector == "none" else args.corrector)
    paths = write_registration(reg, Path(args.output), args.demo, demo, image_path=args.new_image,
                               corrector=args.corrector)
    console = Console()
    for o in reg.objects:
        pose = o.new_pose
        where = (f"x {pose.x:.4f} m, y {pose.y:.4f} m, yaw {pose.yaw:.3f} rad, height {pose.height:.3f} m"
                 if pose is not None else "-")
        console.print(f"{o.name:16s} {o.status.value:10s} {o.method or '-':6s} conf {o.confidence:.2f}  {where}")
    for note in reg.notes:
        console.print(f"[yellow]{note}[/]")
    console.print(f"registration {reg.status.value} ({reg.seconds:.2f} s, {len(reg.obstacles)} obstacles); wrote "
                  + ", ".join(str(p) for p in paths.values()))
    return 0 if reg.status.value == "ok" else 1


def cmd_render_new_scene(args) -> int:
    from rich.console import Console

    from tbbf_planner.perception.scene_image import render_problem_new_scene

    out = Path(args.output)
    demo, image = render_problem_new_scene(args.problem, seed=args.seed)
    out.mkdir(parents=True, exist_ok=True)
    demo.save(out / "demo.npz", overwrite=True)
    image.save(out / "new_image.npz")
    Console().print(f"wrote {out / 'demo.npz'} and {out / 'new_image.npz'}; next: tbbf register "
                    f"{out / 'demo.npz'} {out / 'new_image.npz'} -o OUT/")
    return 0


def register(sub) -> None:
    """Add ``register`` and ``render-new-scene`` to the ``tbbf`` sub-commands."""
    from tbbf_planner.argtypes import non_negative_int
    from tbbf_planner.perception.backends import BACKENDS, DEFAULT_BACKEND

    p = sub.add_parser("register", help="find the demonstration's task objects in an image of a new scene",
                       description="Register the objects the demonstration's Grasp / Use / Release segments act on "
                                   "in an RGB-D image of a new scene (classical backend: table plane from depth, "
                                   "SIFT on top-down warps). Writes registration.json, overlay.png and problem.yaml "
                                   "(for tbbf solve: the demonstration and the image, planned on the perceived "
                                   "scene with its obstacles).",
                       epilog="Exit status: 0 every object found once, 1 ambiguous or missing objects, 2 bad input.")
    p.add_argument("demo", metavar="DEMO.npz", help="a demonstration with labels, image and depth")
    p.add_argument("new_image", metavar="NEW_IMAGE", help="a new-scene image .npz (or an RGB PNG with _depth.png)")
    p.add_argument("-o", "--output", required=True, metavar="OUT/")
    p.add_argument("--corrector", choices=("local", "llm", "none"), default="local",
                   help="LAP-VC on the keyframe prompts: local (convex alignment, default), llm (a vision LLM behind "
                        "an OpenAI-compatible endpoint: TBBF_LLM_ENDPOINT, TBBF_LLM_MODEL, optional "
                        "TBBF_LLM_PROMPT_FILE; none is reachable offline), none")
    p.add_argument("--masks", choices=BACKENDS, default=DEFAULT_BACKEND,
                   help="mask backend: classical (depth and colour, default) or yolo (the trained segmenter, "
                        "weights in models/perception/)")
    p.set_defaults(func=cmd_register)

    r = sub.add_parser("render-new-scene", help="render a generated problem's new scene as an RGB-D image",
                       description="Write OUT/demo.npz (the problem's demonstration, with depth) and "
                                   "OUT/new_image.npz (its new layout rendered with changed lighting and a depth "
                                   "sensor model), the inputs of tbbf register.")
    r.add_argument("problem", metavar="PROBLEM.yaml")
    r.add_argument("-o", "--output", required=True, metavar="OUT/")
    r.add_argument("--seed", type=non_negative_int, default=0, help="seeds the lighting and sensor noise")
    r.set_defaults(func=cmd_render_new_scene)
