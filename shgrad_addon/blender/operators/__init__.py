"""shgrad's operators, one per module (bake.py, clear.py); _checks.py holds
their shared polls and the single place results become reports."""
from __future__ import annotations

import bpy

from .bake import SHGRAD_OT_bake
from .clear import SHGRAD_OT_clear

classes = (SHGRAD_OT_bake, SHGRAD_OT_clear)

# registers in order, unregisters in reverse (Blender's own helper)
register, unregister = bpy.utils.register_classes_factory(classes)
