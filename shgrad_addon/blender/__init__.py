"""The bpy room: everything in shgrad that imports bpy.

Collects the evaluated scene into plain arrays for ``core`` (collect.py), and
holds the settings (properties.py), the bake and clear operators
(operators/, with the bake flow in baking.py and the runtime preview in
state.py), the sidebar panel (panel.py), the viewport overlay (overlay.py) and
the live/undo/load handlers (handlers.py). It converts between Blender data
and arrays; the maths lives in ``core``.

register() registers in dependency order and unregister() undoes it in
reverse, after stopping any bake in flight and freeing the overlay.
"""


def _parts():
    # Imported here, not at module import: importing shgrad_addon.blender must
    # not require a running Blender until registration.
    from . import handlers, operators, panel, properties
    return (properties, operators, panel, handlers)


def register() -> None:
    """Register shgrad's settings, operators, panel and handlers."""
    for part in _parts():
        part.register()


def unregister() -> None:
    """Stop any bake, free the overlay and previews, and unregister in reverse order."""
    from . import baking, overlay, state
    baking.cancel_all(wait=True)
    overlay.disable()
    state.clear_all()
    state.clear_messages()
    for part in reversed(_parts()):
        part.unregister()
