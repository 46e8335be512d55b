"""Perception: the task objects registered from the demonstration image and an image of the new scene.

The paper's ActionREG (Algorithm 2) with a classical default backend (no learned weights): keyframe
prompts (:mod:`~tbbf_planner.perception.prompts`), the table plane and object candidates from RGB-D
(:mod:`~tbbf_planner.perception.segment`, :class:`MaskBackend` for other backends), identity and pose by
SIFT on top-down warps (:mod:`~tbbf_planner.perception.match`), the :class:`Registration` result
(:mod:`~tbbf_planner.perception.result`), its overlay, the new-scene image file
(:mod:`~tbbf_planner.perception.scene_image`) and a benchmark (``python -m tbbf_planner.perception.benchmark``).
Importing this package imports nothing heavy.
"""

from tbbf_planner._lazy import lazy_exports

_EXPORTS = {
    "keyframe_prompts": "prompts", "Prompt": "prompts",
    "ClassicalBackend": "segment", "MaskBackend": "segment", "Candidate": "segment", "Segmentation": "segment",
    "RegisterConfig": "register", "register_views": "register",
    "register_demonstration": "api", "write_registration": "api",
    "Registration": "result",
    "SceneImage": "scene_image", "render_new_scene": "scene_image", "render_problem_new_scene": "scene_image",
}

__all__ = sorted(_EXPORTS)

__getattr__, __dir__ = lazy_exports(__name__, globals(), _EXPORTS)
