"""What the operators share: poll checks that say why (poll_message_set) and
the one place a result becomes a report (STYLE.md: core errors become
reports in exactly one place)."""
from __future__ import annotations

from .. import baking, state

_LEVEL = {'INFO': {'INFO'}, 'WARNING': {'WARNING'}, 'ERROR': {'ERROR'}, 'CANCELLED': {'WARNING'}}


def check_scene(cls, context) -> bool:
    if context.scene is None:
        cls.poll_message_set("No active scene")
        return False
    return True


def check_not_baking(cls, context) -> bool:
    if context.scene.name in baking.running:
        cls.poll_message_set("A bake of this scene is already running (Esc cancels it)")
        return False
    return True


def check_has_preview(cls, context) -> bool:
    if state.get(context.scene.name) is None:
        cls.poll_message_set("This scene has no shgrad preview to clear")
        return False
    return True


def report_result(op, scene, level: str, message: str):
    state.set_message(scene.name, level, message)
    op.report(_LEVEL[level], message)
    return {'CANCELLED'} if level in ('ERROR', 'CANCELLED') else {'FINISHED'}
