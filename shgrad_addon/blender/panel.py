"""The sidebar panel (3D viewport > N > shgrad): settings, Bake/Clear, and
what the plan decided for the current preview."""
from __future__ import annotations

import bpy

from ..core import glossy
from . import baking, overlay, state

_ICON = {'INFO': 'INFO', 'WARNING': 'ERROR', 'ERROR': 'CANCEL', 'CANCELLED': 'X'}


def _mib(n: int) -> str:
    return f"{n / 2**20:.1f} MiB"


class SHGRAD_PT_preview(bpy.types.Panel):
    bl_label = "shgrad Preview"
    bl_idname = "SHGRAD_PT_preview"
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "shgrad"

    def draw(self, context):
        layout = self.layout
        scene = context.scene
        props = scene.shgrad

        col = layout.column(align=True)
        col.prop(props, "order_mode", expand=True)
        sub = col.row()
        sub.enabled = props.order_mode == 'FIXED'
        sub.prop(props, "order")
        col = layout.column(align=True)
        col.prop(props, "tolerance")
        col.prop(props, "grid_detail")
        col.prop(props, "shadows")
        col.prop(props, "polygon_tolerance")
        col = layout.column(align=True)
        col.prop(props, "show_preview")
        col.prop(props, "exposure")
        col.prop(props, "live_update")
        col.prop(props, "auto_rebake")

        row = layout.row(align=True)
        if baking.refining(scene.name):
            row.label(text="Refining sample points for the moved lights (until then the interpolation "
                           "bound is the bake's, for the lights where they were)", icon='TIME')
        elif scene.name in baking.running:
            job = baking.running[scene.name]
            row.label(text=f"Baking: {job.phase} {100 * job.progress():.0f}% (Esc cancels)", icon='TIME')
        else:
            row.operator("shgrad.bake", icon='LIGHT_AREA')
            row.operator("shgrad.clear", icon='X', text="Clear")

        msg = state.message(scene.name)
        if msg:
            layout.label(text=msg[1], icon=_ICON.get(msg[0], 'INFO'))

        preview = state.get(scene.name)
        if preview is None:
            layout.label(text="No preview baked")
            return
        _draw_preview(layout, preview)


def _draw_preview(layout, preview: state.Preview) -> None:
    plan, c, bake = preview.plan, preview.collected, preview.bake
    if preview.stale:
        layout.label(text=preview.stale, icon='ERROR')
    box = layout.box()
    found = bake.lights.light_count
    # the grid holds the lights being previewed, live edits included (plan.kept is as planned)
    previewed = bake.grid.lights.light_count
    dropped = {k: len(v) for k, v in plan.dropped.items() if len(v)}
    box.label(text=f"Lights: {found} found, {previewed} previewed, "
                   f"{len(preview.light_left_out)} objects left out")
    kinds = {k: n for k, n in getattr(c, "light_kinds", {}).items() if n}
    if set(kinds) - {"polygons"}:
        names = dict(polygons="polygons (emissive faces, area lights)", point="point", spot="spot", sun="sun")
        box.label(text="  by type: " + ", ".join("world" if k == "world" else f"{n} {names.get(k, k)}"
                                                 for k, n in kinds.items()))
    for reason, n in dropped.items():
        box.label(text=f"  {n} dropped: {reason}")
    for name, why in preview.light_left_out[:8]:
        box.label(text=f"  {name}: {why}", icon='LIGHT')
    if len(preview.light_left_out) > 8:
        box.label(text=f"  ... and {len(preview.light_left_out) - 8} more")
    for note in list(preview.light_notes)[:6] + list(plan.notes)[:4]:
        box.label(text=note, icon='INFO')

    box = layout.box()
    box.label(text=f"Receivers: {len(c.receivers)} vertices in {len(c.receiver_objects)} objects")
    r = c.refinement
    if r is not None and r.added:
        box.label(text=f"  {r.added} sample points added where the lighting needs them "
                       f"({_mib(r.added_bytes)}; interpolation error {r.error_rms:.1e} RMS)")
    box.label(text=f"SH order {plan.order} ({plan.order ** 2} coefficients)")
    box.label(text=f"Grid: {plan.nodes} nodes, {plan.occupied_cells} cells "
                   f"({plan.shape[0]}x{plan.shape[1]}x{plan.shape[2]})")
    box.label(text=f"Memory: {_mib(plan.memory_bytes)}")
    box.label(text=f"Bake: {preview.plan_seconds + preview.bake_seconds:.2f} s "
                   f"(plan {preview.plan_seconds:.2f} s)")
    box.label(text=f"Estimated error: {plan.truncation_error:.1e} truncation, tolerance {plan.tolerance:g}")
    glossy_rows = len(bake.glossy) if bake is not None and bake.glossy is not None else 0
    if glossy_rows:
        box.label(text=f"Glossy: {glossy_rows} vertices at {glossy.draw_order(bake, None)} bands, "
                       f"interpolated {overlay.glossy_interpolation_label()}")
    if getattr(bake, "shadowed", False):
        box.label(text=f"Shadows: {plan.shadow_rays} rays/vertex; {bake.shadow_cache.message}")
        if bake.visibility_stale:
            box.label(text="Shadows: refining for the moved lights (drawn with their visibility "
                           "before the drag until then)", icon='TIME')
        band = bake.shadow_band_error
        if band and band["order"] in band["by_order"]:
            N = band["order"]
            box.label(text=f"Shadow band limit at order {N}: >= {100 * band['by_order'][N]:.1f} % RMS "
                           f"(edges blur ~{180 / N:.0f} deg)")
    if preview.updates:
        box.label(text=f"Last light edit: {1000 * preview.last_update_seconds:.1f} ms, "
                       f"{preview.last_update_polygons} polygons evaluated")
        shade = getattr(bake, "last_shade", None)
        if shade is not None:
            box.label(text=f"Reshaded {100 * shade.touched / max(len(bake.receivers), 1):.0f} % of the vertices "
                           f"(the rest within {100 * bake.incremental_tolerance:.2g} % of RMS)")




classes = (SHGRAD_PT_preview,)


# registers in order, unregisters in reverse (Blender's own helper)
register, unregister = bpy.utils.register_classes_factory(classes)
