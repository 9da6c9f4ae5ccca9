"""From a collected scene to a PreviewBake, the one way every entry point does it.

``bake_scene`` runs the steps below, in this order, with a BakeSettings (core/settings.py): the
viewport's bake job (blender/state.py), the batch command (batch.py) and the demo (cli.py) all
call it, and none decides which features a bake has. A caller times the steps, reports
progress or stops between them through its ``stage`` hook:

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

from dataclasses import dataclass
from typing import Callable

from .bake import PreviewBake, ShadowInputs, shadowed_transfer
from .plan import BakePlan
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


@dataclass(frozen=True, eq=False)
class SceneBake:
    """What bake_scene made: the scene as baked (its receivers refined into the preview mesh),
    the refinement (None: not refined here), the shadow casters and the cache holding their
    traced rows (None unshadowed), what this bake's trace did (retraced receivers, message),
    the plan and the bake."""
    collected: object
    refinement: object
    casters: ShadowInputs | None
    shadow_cache: object
    traced: tuple | None
    plan: BakePlan
    bake: PreviewBake


def _run(name: str, fn):
    return fn()


def bake_scene(collected, settings: BakeSettings, *, refine: bool = True, previous=None, shadow_cache=None,
               job=None, stage: Callable = _run, plan_note: str | None = None) -> SceneBake:
    """Every step from a collected scene to its PreviewBake. refine: make the preview mesh first
    (False: the receivers are the preview mesh already, e.g. the demo's, or the caller made it);
    previous: the installed preview's scene, refined on (preview_mesh); shadow_cache: the
    previous bake's, so that only what changed re-traces; job: progress and cancel of the trace
    and the bake; stage(name, fn) -> fn(): runs each step ("refine receivers", "plan", "trace
    shadows", "bake"), so the caller can time it, show its phase or stop before it; plan_note:
    a note put first in the plan's (the refinement's description when refine is on)."""
    refinement = None
    if refine:
        collected, refinement = stage("refine receivers", lambda: preview_mesh(collected, settings, previous=previous))
        plan_note = refinement.describe()
    casters = occluders(collected, settings)
    the_plan = stage("plan", lambda: plan(collected, settings, casters))
    if plan_note is not None:
        the_plan.notes.insert(0, plan_note)
    traced = None
    if casters is not None:
        shadow_cache = stage("trace shadows", lambda: trace(the_plan, collected, casters, shadow_cache, job=job))
        # (the bake's own lookup of these rows then says "cached": this is what the trace did)
        traced = (int(shadow_cache.retraced), shadow_cache.message)
    bake = stage("bake", lambda: build(the_plan, collected, casters, shadow_cache, job=job))
    return SceneBake(collected, refinement, casters, bake.shadow_cache if casters is not None else None, traced,
                     the_plan, bake)
