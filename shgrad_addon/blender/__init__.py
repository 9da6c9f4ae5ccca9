"""The bpy room: everything in shgrad that imports bpy.

Collects the evaluated scene into plain arrays for ``core`` (lights, receivers),
and holds properties, operators, panels, the viewport overlay and handlers. It
converts between Blender data and arrays; the maths lives in ``core``.

Placeholder: a later issue fills ``register()``/``unregister()`` with the classes,
properties and handlers (registered in order, unregistered in reverse).
"""


def register() -> None:
    """Register shgrad's Blender classes and handlers (none yet)."""


def unregister() -> None:
    """Unregister what ``register()`` registered, in reverse order (none yet)."""
