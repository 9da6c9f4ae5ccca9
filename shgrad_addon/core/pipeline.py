"""From a collected scene to a PreviewBake, the one way every entry point does it.

The viewport's bake job (blender/state.py) and the batch command (batch.py) both run these
steps, in this order, with a BakeSettings (core/settings.py); neither decides which features a
bake has. Each step is its own function so that each caller can time it, report progress or
stop between steps:

1. ``preview_mesh``: the receivers refined into the preview mesh (core/refine.py), for the
   shadowed radiance too when shadows are on;
2. ``occluders``: what casts shadows (None unshadowed);
3. ``plan``: order, grid and stiff cells for the tolerance, with the shadow rays' cost;
4. ``trace``: the shadowed transfer through the previous bake's cache (only what changed);
5. ``build``: the PreviewBake, its glossy receivers and emitters' hidden light included.

``collected`` is any dataclass with the fields of blender/collect.py's CollectedScene that the
steps read: lights, receivers, receiver_triangles, receiver_objects, receiver_key and
receiver_casts_shadow.
"""
from __future__ import annotations

from .bake import PreviewBake, ShadowInputs, shadowed_transfer
from .planner import plan_scene
from .refine import refined_scene
from .settings import BakeSettings


def preview_mesh(collected, settings: BakeSettings, *, previous=None):
    """(collected with its receivers refined, the Refinement). previous: the installed preview's
    scene, whose preview mesh is refined on while the receivers are the same."""
    return refined_scene(collected, settings.tolerance, previous=previous, shadows=settings.shadows)


def occluders(collected, settings: BakeSettings) -> ShadowInputs | None:
    """The shadow casters of a shadowed bake (the receivers' own triangles, less the objects
    whose Ray Visibility > Shadow is off), None when shadows are off."""
    if not settings.shadows:
        return None
    return ShadowInputs.from_receiver_mesh(collected.receivers, collected.receiver_triangles,
                                           collected.receiver_objects,
                                           casts_shadow=getattr(collected, "receiver_casts_shadow", None))


def plan(collected, settings: BakeSettings, casters: ShadowInputs | None):
    return plan_scene(collected.lights, collected.receivers, settings.tolerance, order=settings.order,
                      max_nodes_per_axis=settings.grid_detail, shadows=casters is not None,
                      occluder_triangles=0 if casters is None else len(casters.triangles))


def trace(the_plan, collected, casters: ShadowInputs | None, shadow_cache=None, *, job=None):
    """The shadowed transfer cache holding this plan's rows (re-tracing only what changed since
    `shadow_cache`), None unshadowed."""
    if casters is None:
        return None
    # rays end at the lights' surfaces, as the bake's own lookup asks, so that it finds them cached
    return shadowed_transfer(the_plan, collected.receivers, casters, shadow_cache, lights=collected.lights,
                             job=job)[1]


def build(the_plan, collected, casters: ShadowInputs | None, shadow_cache=None, *, job=None) -> PreviewBake:
    return PreviewBake.build(the_plan, collected.lights, collected.receivers, job=job, shadows=casters,
                             shadow_cache=shadow_cache if casters is not None else None)
