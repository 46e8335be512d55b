"""One trial from images: ``tbbf run DEMO.npz NEW_IMAGE -o OUT/`` and :func:`run_from_images`.

The stages, each with its artefact in ``OUT/``:

1. **segment** the demonstration with the shipped MGSF (``segments.json``; its labels, if it has any,
   are not used);
2. **bind** each predicted segment to the object it acts on, by the binding rule on the objects the
   demonstration IMAGE shows (:func:`tbbf_planner.perception.demo_scene.bind_on_demo_image`: no scene
   record needed; where the demonstration has one, it only names the perceived objects; ``bindings.json``);
3. **register** the bound objects in the new image (:func:`tbbf_planner.perception.api.register_demonstration`,
   prompted by the PREDICTED segments' keyframes; ``registration.json``, ``overlay.png``): an ambiguous or
   incomplete registration stops the run with a named error (field ``registration``);
4. **transfer, retime, simulate** on the perceived scene (:func:`tbbf_planner.perception.api.perceived_inputs`;
   the artefacts of :func:`tbbf_planner.pipeline.run_problem`). The simulation and its criteria use the
   true scene when the image file carries it (a generated image does, ``true_scene_json``), else the
   perceived one; ``summary.json``'s ``judged_in`` says which.

Light at import (the ``tbbf`` parser loads it for the ``run`` verb): everything heavy is imported when a
run starts.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

__all__ = ["run_from_images", "register"]

log = logging.getLogger(__name__)


def _front(demo, image, checkpoint, out: Path):
    """Segment -> bind -> register -> the perceived problem, writing each step's artefact into ``out``."""
    from tbbf_planner.errors import ValidationError
    from tbbf_planner.io import write_json
    from tbbf_planner.perception.api import (check_registration, perceived_inputs, prompted_by,
                                             register_demonstration, write_registration)
    from tbbf_planner.scene import Scene
    from tbbf_planner.perception.demo_scene import bind_on_demo_image
    from tbbf_planner.stages import predict_segments
    from tbbf_planner.transfer import make_problem

    seg = predict_segments(demo, checkpoint)
    write_json(out / "segments.json", seg.to_dict())
    if seg.status != "ok":
        raise ValidationError(f"the segmenter failed: {seg.message}", file=demo.source, field="segments",
                              expected="a demonstration the shipped segmenter can read")
    bound = bind_on_demo_image(seg.segments, demo, file=demo.source)
    write_json(out / "bindings.json", bound.to_dict())
    segs = list(bound.segments)
    demo_r = prompted_by(demo, segs)  # prompted by the predicted segments' keyframes, objects by their bindings
    reg = register_demonstration(demo_r, image)
    write_registration(reg, out, None)
    check_registration(reg, image.source)
    demo_p, poses = perceived_inputs(reg, demo_r, file=image.source)
    problem = make_problem(demo_p, poses, segments=segs)
    true = None if image.true_scene is None else Scene.from_dict(image.true_scene, file=image.source)
    return dataclasses.replace(problem, perceived=True, true_scene=true)


def run_from_images(demo, new_image, out_dir: str | Path, *, checkpoint: str | Path | None = None,
                    simulate: bool = True, plots: bool = True, html: bool = False, sim_progress=None,
                    **solver_options):
    """Run the planner from a demonstration and an image of the new scene (module docstring).

    Args:
        demo: a :class:`~tbbf_planner.demo.Demonstration` (with its image, depth and camera calibration)
            or the path of its ``.npz``.
        new_image: a :class:`~tbbf_planner.perception.scene_image.SceneImage` or the path of one (``.npz``,
            or an RGB PNG with ``<stem>_depth.png``, taken with the demonstration's camera).
        out_dir: the result folder (a :class:`~tbbf_planner.run_folder.RunFolder`).
        checkpoint: another segmentation checkpoint (None: the shipped MGSF).
        simulate, plots, html, sim_progress, solver_options: as for :func:`tbbf_planner.pipeline.run_problem`.

    Returns:
        the :class:`~tbbf_planner.pipeline.PipelineResult`.

    Raises:
        ValidationError: unreadable inputs, another camera, a failed segmentation or a registration that
            is ambiguous or incomplete (each naming the file and field).
    """
    from tbbf_planner.demo import Demonstration
    from tbbf_planner.perception.api import demo_camera
    from tbbf_planner.perception.scene_image import SceneImage
    from tbbf_planner.pipeline import run_prepared

    demo_file = str(demo) if isinstance(demo, (str, Path)) else demo.source
    if isinstance(demo, (str, Path)):
        demo = Demonstration.load(demo)
    image_file = str(new_image) if isinstance(new_image, (str, Path)) else new_image.source
    if isinstance(new_image, (str, Path)):
        new_image = SceneImage.load(new_image, camera=demo_camera(demo)[0])
    ckpt = None if checkpoint is None else Path(checkpoint)
    inputs = {"demo": demo_file, "new_image": image_file, "checkpoint": None if ckpt is None else str(ckpt),
              "simulate": simulate}
    return run_prepared(lambda out: _front(demo, new_image, ckpt, out), out_dir, command="run", inputs=inputs,
                        simulate=simulate, plots=plots, html=html, sim_progress=sim_progress, **solver_options)


def cmd_run(args) -> int:
    from rich.console import Console

    from tbbf_planner.progress import bars_wanted, progress_bar
    from tbbf_planner.run_images import run_from_images

    console = Console(quiet=args.quiet)
    opts = {} if args.max_iter is None else {"max_iter": args.max_iter}
    with progress_bar("simulating", unit="s", console=console, waiting="segmenting, registering, solving ...",
                      enabled=bars_wanted(quiet=args.quiet, json=False)) as sim_progress:
        res = run_from_images(args.demo, args.new_image, Path(args.output), checkpoint=args.checkpoint,
                              simulate=not args.no_sim, plots=not args.no_plots, sim_progress=sim_progress, **opts)
    s = res.to_dict()
    verdict = ("[bold green]SUCCESS[/]" if res.success else "[bold yellow]PLANNED[/] (not simulated)"
               if s["verdict"] == "planned" else "[bold red]NOT SUCCESSFUL[/]")
    judged = f", judged in the {s['judged_in']} scene" if s.get("judged_in") else ""
    Console().print(f"{verdict}: transfer {s['transfer']}, timing {s['timing']}, simulation {s['simulation']}"
                    f"{judged}; artefacts in {args.output}")
    return 0 if res.success or (args.no_sim and s["verdict"] == "planned") else 1


def register(sub) -> None:
    """Add ``run`` to the ``tbbf`` sub-commands (light: nothing heavy is imported until it runs)."""
    from tbbf_planner.argtypes import positive_int

    u = sub.add_parser("run", help="one trial from images: segment, bind, register, transfer, retime, simulate",
                       description="Run the planner from a demonstration and an RGB-D image of the new scene: the "
                                   "shipped MGSF segments the demonstration, the segments are bound to objects, the "
                                   "objects are registered in the new image, and the transfer, retiming and "
                                   "simulation run on the perceived scene (simulated and judged in the true scene "
                                   "when the image file carries it). Every stage's output is kept in OUT/.",
                       epilog="Exit status: 0 success (or planned, with --no-sim), 1 the task failed, 2 bad input "
                              "or a failed registration (the message names it).")
    u.add_argument("demo", metavar="DEMO.npz", help="a demonstration with its image, depth and camera calibration")
    u.add_argument("new_image", metavar="NEW_IMAGE", help="a new-scene image .npz (or an RGB PNG with _depth.png)")
    u.add_argument("-o", "--output", required=True, metavar="OUT/")
    u.add_argument("--checkpoint", default=None, help="another segmentation checkpoint (default: the shipped MGSF)")
    u.add_argument("--max-iter", type=positive_int, default=None, help="solver iteration limit")
    u.add_argument("--no-sim", action="store_true", help="plan and retime only (no verdict of success)")
    u.add_argument("--no-plots", action="store_true")
    u.add_argument("-q", "--quiet", action="store_true", help="print only the verdict line")
    u.set_defaults(func=cmd_run)
