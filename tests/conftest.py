"""Shared test setup.

- The repository root goes on sys.path so `shgrad_addon` imports from the
  checkout (it is not pip-installed); tests/ goes on it for the independent
  reference implementations in tests/oracle.
- BLENDER_USER_RESOURCES points at a throwaway directory before anything can
  import bpy (STACK.md: otherwise bpy writes into ~/.config/blender).
"""
from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent
for p in (str(ROOT), str(TESTS)):
    if p not in sys.path:
        sys.path.insert(0, p)

os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="shgrad-blender-user-"))
