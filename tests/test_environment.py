"""The environment scripts/setup.sh builds, and the import walls of DESIGN.md "Layout".

Each check runs in a fresh subprocess of the test venv's interpreter, so that what one
test imports (bpy above all) cannot leak into another's result.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Modules that only exist inside Blender (bpy and its companions) and the
# headless-rendering libraries that core/ must not touch either.
BLENDER_MODULES = ("bpy", "_bpy", "bpy_extras", "bmesh", "gpu", "gpu_extras", "mathutils", "bl_math")
RENDER_MODULES = ("moderngl", "glcontext", "OpenImageIO")

README_TEST_COMMAND = "bash scripts/setup.sh && .venv/bin/python -m pytest -q"


def run_python(code: str, tmp_path: Path, timeout: float = 120.0) -> subprocess.CompletedProcess:
    """Run `code` in a fresh interpreter of this venv, cwd = repository root."""
    env = dict(os.environ)
    # STACK.md: without this, importing bpy writes into ~/.config/blender.
    env["BLENDER_USER_RESOURCES"] = str(tmp_path / "blender_user")
    env.pop("PYTHONPATH", None)
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def blocked_import_code(blocked: tuple[str, ...], target: str) -> str:
    """Code that imports `target` with every module in `blocked` made unimportable.

    A meta-path finder records each attempt and raises ModuleNotFoundError, so a
    guarded `try: import bpy except ImportError` is reported too, not just a crash.
    """
    return f"""
        import importlib.abc, json, sys
        sys.path.insert(0, {str(ROOT)!r})
        BLOCKED = {blocked!r}
        attempts = []

        class WallBlocker(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name.partition(".")[0] in BLOCKED:
                    attempts.append(name)
                    raise ModuleNotFoundError(f"{{name}} is blocked by the wall test", name=name)
                return None

        sys.meta_path.insert(0, WallBlocker())
        for name in list(sys.modules):
            if name.partition(".")[0] in BLOCKED:
                del sys.modules[name]

        import {target}
        loaded = sorted(m for m in sys.modules if m.partition(".")[0] in BLOCKED)
        print(json.dumps({{"attempts": attempts, "loaded": loaded}}))
    """


def assert_wall_holds(proc: subprocess.CompletedProcess, target: str) -> None:
    assert proc.returncode == 0, f"importing {target} failed with bpy & co. blocked:\n{proc.stderr}"
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["attempts"] == [], f"{target} tried to import {result['attempts']}"
    assert result["loaded"] == [], f"{target} loaded {result['loaded']}"


def test_bpy_imports_in_the_test_venv_and_is_at_least_5_0_1(tmp_path):
    proc = run_python(
        """
        import json, os, bpy, numpy
        print(json.dumps({
            "version": list(bpy.app.version),
            "background": bpy.app.background,
            "user_resources": bpy.utils.resource_path("USER"),
            "numpy": numpy.__version__,
        }))
        """,
        tmp_path,
    )
    assert proc.returncode == 0, f"import bpy failed:\n{proc.stderr}"
    info = json.loads(proc.stdout.strip().splitlines()[-1])
    print(f"bpy.app.version = {tuple(info['version'])}, numpy {info['numpy']}")
    assert tuple(info["version"]) >= (5, 0, 1)
    assert info["background"] is True
    # STACK.md: numpy 2 breaks bpy 5.0.1.
    assert int(info["numpy"].split(".")[0]) < 2
    # BLENDER_USER_RESOURCES was honoured: nothing goes to ~/.config/blender.
    assert Path(info["user_resources"]).resolve().is_relative_to((tmp_path / "blender_user").resolve())


def test_core_imports_with_bpy_gpu_mathutils_moderngl_and_oiio_unimportable(tmp_path):
    if not (ROOT / "shgrad_addon" / "core" / "__init__.py").exists():
        pytest.skip("shgrad_addon/core/__init__.py does not exist yet, so there is no core wall to test")
    target = "shgrad_addon.core"
    proc = run_python(blocked_import_code(BLENDER_MODULES + RENDER_MODULES, target), tmp_path)
    assert_wall_holds(proc, target)


@pytest.mark.parametrize("target", ["shgrad_addon", "shgrad_addon.render"])
def test_package_root_and_render_import_without_bpy(tmp_path, target):
    # The package root imports bpy only inside register(); render/ never imports bpy.
    proc = run_python(blocked_import_code(BLENDER_MODULES, target), tmp_path)
    assert_wall_holds(proc, target)


def test_ci_runs_the_readme_test_command_verbatim():
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    assert README_TEST_COMMAND in readme
    assert f"TEST_CMD='{README_TEST_COMMAND}'" in ci
