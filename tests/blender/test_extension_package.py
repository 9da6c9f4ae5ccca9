"""The installable extension zip, installed into real bpy like a user would.

The zip is built once per session (tools/build_extension.py). Every Blender scenario runs
in a fresh interpreter with its own BLENDER_USER_RESOURCES, so that installed extensions,
enabled add-ons and unpacked wheels never leak between scenarios or into ~/.config.

The test venv also has shgrad_native installed (scripts/setup.sh). Inside each scenario
a meta-path finder hides that copy, so shgrad_native can only be imported from the wheel
the extension itself shipped and Blender unpacked: a zip without a working wheel fails.
"""
from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tools"))
import build_extension  # noqa: E402  (tools/ is not a package)
import dev_install  # noqa: E402

PKG = "bl_ext.user_default.shgrad"

# Common to every scenario: paths, the finder that hides the venv's shgrad_native, helpers.
PRELUDE = r'''
import importlib, importlib.machinery, json, os, pkgutil, site, sys

USER = os.environ["BLENDER_USER_RESOURCES"]
EXT_SITE = os.path.join(USER, "extensions", ".local", "lib",
                        "python%d.%d" % sys.version_info[:2], "site-packages")
VENV_SITES = {os.path.realpath(p) for p in site.getsitepackages()}


# In the test venv but not in Blender's own Python (which bundles numpy and OpenImageIO).
BLENDER_LACKS = {"moderngl", "glcontext"}


class LikeBlender:
    """shgrad_native may come from anywhere but the test venv's site-packages;
    moderngl and glcontext, which Blender does not ship, are not importable at all."""

    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in BLENDER_LACKS:
            raise ModuleNotFoundError("No module named %r (Blender's Python has none)" % name, name=name)
        if name != "shgrad_native":
            return None
        dirs = [p for p in sys.path if os.path.realpath(p or ".") not in VENV_SITES]
        spec = importlib.machinery.PathFinder.find_spec(name, dirs)
        if spec is None:
            raise ModuleNotFoundError("shgrad_native: no copy outside the test venv", name=name)
        return spec


sys.meta_path.insert(0, LikeBlender())

import bpy

prefs = bpy.context.preferences
R = {}


def repo_index(module):
    return next(i for i, r in enumerate(prefs.extensions.repos) if r.module == module)


def enabled(module):
    return module in {a.module for a in prefs.addons}


def registered_names(prefix):
    """bpy.types entries (registered classes) defined in modules under prefix."""
    out = []
    for name in dir(bpy.types):
        cls = getattr(bpy.types, name, None)
        if isinstance(cls, type) and getattr(cls, "__module__", "").startswith(prefix):
            out.append(name)
    return sorted(out)


def scene_props():
    return sorted(k for k in bpy.types.Scene.bl_rna.properties.keys() if k.startswith("shgrad"))


def handlers_from(prefix):
    found = []
    for hname in dir(bpy.app.handlers):
        hlist = getattr(bpy.app.handlers, hname)
        if isinstance(hlist, list):
            found += [hname + ":" + getattr(f, "__name__", "?") for f in hlist
                      if getattr(f, "__module__", "").startswith(prefix)]
    return found


def native_files():
    return sorted(n for n in os.listdir(EXT_SITE) if n.startswith("shgrad_native")) \
        if os.path.isdir(EXT_SITE) else []


def use_package(pkg):
    """Imports the add-on's modules under their Blender name and runs the kernel once."""
    mod = importlib.import_module(pkg)
    failed, headless_only = {}, []
    for info in pkgutil.walk_packages(mod.__path__, pkg + "."):
        if info.name.endswith(".__main__"):  # runs the CLI when imported
            continue
        try:
            importlib.import_module(info.name)
        except ModuleNotFoundError as exc:
            if (exc.name or "").partition(".")[0] in BLENDER_LACKS:
                headless_only.append(info.name)  # the moderngl renderer: CLI only, never loaded in Blender
            else:
                failed[info.name] = "%s: %s" % (type(exc).__name__, exc)
        except Exception as exc:
            failed[info.name] = "%s: %s" % (type(exc).__name__, exc)
    core = importlib.import_module(pkg + ".core")
    native = core._native.module()
    lights = core.LightSet.from_polygons([[0, 0, 1], [1, 0, 1], [0, 1, 1]], [3], [[1.0, 1.0, 1.0]],
                                         two_sided=True)
    coeffs = core.sh_eval([[0.2, 0.2, 0.0]], lights, 2, gradients=False, threads=1)
    coeffs = coeffs[0] if isinstance(coeffs, tuple) else coeffs
    return {
        "import_failures": failed,
        "headless_only_modules": headless_only,
        "native_file": native.__file__,
        "native_version": core.native_version(),
        "dc_coeff": float(coeffs[0, 0, 0]),
        "absolute_imports": sorted(m for m in sys.modules if m == "shgrad_addon" or m.startswith("shgrad_addon.")),
    }


def done():
    print("RESULT " + json.dumps(R))
'''


def run_scenario(body: str, user_dir: Path, cwd: Path, timeout: float = 120.0) -> tuple[dict, str]:
    """Runs PRELUDE + body in a fresh venv interpreter; returns (R, all output)."""
    env = dict(os.environ)
    env["BLENDER_USER_RESOURCES"] = str(user_dir)
    env.pop("PYTHONPATH", None)
    # cwd outside the checkout: `shgrad_addon` must not be importable, only the extension.
    proc = subprocess.run([sys.executable, "-c", PRELUDE + textwrap.dedent(body)], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=timeout)
    output = proc.stdout + proc.stderr
    assert proc.returncode == 0, f"scenario failed (exit {proc.returncode}):\n{output}"
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    assert lines, f"scenario printed no result:\n{output}"
    return json.loads(lines[-1][len("RESULT "):]), output


def error_lines(output: str) -> list[str]:
    words = ("Traceback", "Error", "ERROR", "Exception", "FATAL", "failed")
    return [ln for ln in output.splitlines() if not ln.startswith("RESULT ") and any(w in ln for w in words)]


@pytest.fixture(scope="session")
def ext_zip(tmp_path_factory) -> Path:
    return build_extension.build_extension(tmp_path_factory.mktemp("ext_dist"), log=lambda *_: None)


@pytest.fixture(scope="module")
def enabled_state(ext_zip, tmp_path_factory):
    """Install from the zip with enable_on_install=True and use the add-on (one process)."""
    tmp = tmp_path_factory.mktemp("ext_enabled")
    body = f'''
    R["install"] = sorted(bpy.ops.extensions.package_install_files(
        filepath={str(ext_zip)!r}, repo="user_default", enable_on_install=True))
    R["enabled"] = enabled({PKG!r})
    R["pkg_init"] = os.path.isfile(os.path.join(USER, "extensions", "user_default", "shgrad", "__init__.py"))
    R["ext_site"] = EXT_SITE
    R["native_files"] = native_files()
    R.update(use_package({PKG!r}))
    R["ops"] = sorted(dir(bpy.ops.shgrad))
    R["panels"] = [n for n in registered_names({PKG!r})
                   if issubclass(getattr(bpy.types, n), bpy.types.Panel)
                   and getattr(bpy.types, n).bl_space_type == "VIEW_3D"
                   and getattr(bpy.types, n).bl_region_type == "UI"]
    done()
    '''
    result, output = run_scenario(body, tmp / "user", tmp)
    return result, output


def test_zip_contents(ext_zip):
    assert ext_zip.name == "shgrad-%s.zip" % build_extension.read_manifest()["version"]
    with zipfile.ZipFile(ext_zip) as zf:
        names = sorted(n for n in zf.namelist() if not n.endswith("/"))
        manifest = zf.read("blender_manifest.toml")
        wheels = [n for n in names if n.startswith("wheels/")]
        assert len(wheels) == 1 and wheels[0].endswith("-cp311-abi3-linux_x86_64.whl"), wheels
        assert zf.read(wheels[0]) == (ROOT / "build" / "wheels" / Path(wheels[0]).name).read_bytes()
        sources = {n: zf.read(n).decode() for n in names if n.endswith(".py")}
    assert manifest == (ROOT / "blender_manifest.toml").read_bytes()
    assert "__init__.py" in names and "core/__init__.py" in names and "blender/__init__.py" in names
    for n in names:
        top = n.split("/")[0]
        assert top not in ("tests", "native", "bench", "tools", "scripts", "build", "shgrad_addon"), n
        assert "__pycache__" not in n and not n.endswith((".pyc", ".so", ".c", ".h")), n
    # Every shipped module is one of shgrad_addon's, and none imports the package absolutely
    # (Blender loads it as bl_ext.<repo>.shgrad, where `shgrad_addon` does not exist).
    expected = {p.relative_to(ROOT / "shgrad_addon").as_posix() for p in (ROOT / "shgrad_addon").rglob("*.py")
                if "__pycache__" not in p.parts}
    assert set(sources) == expected
    for name, text in sources.items():
        for node in ast.walk(ast.parse(text, name)):
            mods = []
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                mods = [node.module or ""]
            assert not any(m == "shgrad_addon" or m.startswith("shgrad_addon.") for m in mods), \
                f"{name}:{node.lineno}: absolute import of shgrad_addon; use a relative import"


def test_zip_validates(ext_zip):
    proc = subprocess.run([sys.executable, str(build_extension.blender_ext_path()), "validate", str(ext_zip)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Success" in proc.stdout, proc.stdout


def test_missing_wheel_is_a_clear_error():
    with pytest.raises(build_extension.BuildError, match=r"setup\.sh|blender_manifest\.toml"):
        build_extension.ensure_wheel("shgrad_native-99.0-cp311-abi3-linux_x86_64.whl", build_missing=False)


def test_install_enables_and_loads_own_native_wheel(enabled_state):
    r, output = enabled_state
    assert r["install"] == ["FINISHED"], output
    assert r["enabled"], output
    assert r["pkg_init"]
    assert "shgrad_native.abi3.so" in r["native_files"], r["native_files"]
    # The add-on's kernel is the wheel Blender unpacked, not the test venv's copy.
    assert Path(r["native_file"]).resolve().parent == Path(r["ext_site"]).resolve(), r["native_file"]
    assert r["native_version"] == build_extension.read_manifest()["version"]
    assert r["dc_coeff"] > 0.0
    assert r["import_failures"] == {}, r["import_failures"]
    assert r["absolute_imports"] == [], "the add-on imported shgrad_addon: " + ", ".join(r["absolute_imports"])
    assert not error_lines(output), output


def test_operators_and_panel_registered(enabled_state):
    r, output = enabled_state
    # shgrad.bake / shgrad.clear and the sidebar panel come with the bake/UI work (issue 4).
    assert "bake" in r["ops"] and "clear" in r["ops"], f"bpy.ops.shgrad has {r['ops']}"
    assert r["panels"], "no 3D-viewport sidebar panel registered by shgrad"


def test_disable_and_uninstall_leave_nothing(ext_zip, tmp_path):
    body = f'''
    assert bpy.ops.extensions.package_install_files(
        filepath={str(ext_zip)!r}, repo="user_default", enable_on_install=True) == {{"FINISHED"}}
    R["enabled"] = enabled({PKG!r})
    R["native_enabled"] = native_files()
    R["classes_before"] = registered_names({PKG!r})
    R["ops_before"] = sorted(dir(bpy.ops.shgrad))
    R_before_props = scene_props()
    R["disable"] = sorted(bpy.ops.preferences.addon_disable(module={PKG!r}))
    R["enabled_after_disable"] = enabled({PKG!r})
    R["classes_after"] = registered_names({PKG!r})
    R["ops_after"] = sorted(dir(bpy.ops.shgrad))
    R["handlers_after"] = handlers_from({PKG!r})
    R["scene_props_before"] = R_before_props
    R["scene_props_after"] = scene_props()
    R["uninstall"] = sorted(bpy.ops.extensions.package_uninstall(
        repo_index=repo_index("user_default"), pkg_id="shgrad"))
    R["pkg_dir_after"] = os.path.exists(os.path.join(USER, "extensions", "user_default", "shgrad"))
    R["native_after"] = native_files()
    R["enabled_after_uninstall"] = enabled({PKG!r})
    done()
    '''
    r, output = run_scenario(body, tmp_path / "user", tmp_path)
    assert r["enabled"], output
    assert r["disable"] == ["FINISHED"] and not r["enabled_after_disable"], output
    assert r["classes_after"] == [], f"still registered after disable: {r['classes_after']} (before: {r['classes_before']})"
    assert r["ops_after"] == [], f"operators left after disable: {r['ops_after']} (before: {r['ops_before']})"
    assert r["handlers_after"] == [], f"handlers left after disable: {r['handlers_after']}"
    assert r["scene_props_after"] == [], f"Scene properties left after disable: {r['scene_props_after']}"
    assert "shgrad_native.abi3.so" in r["native_enabled"], "the wheel was not unpacked"
    assert r["uninstall"] == ["FINISHED"], output
    assert not r["pkg_dir_after"], "the extension's files are still installed"
    assert r["native_after"] == [], f"unpacked wheel left behind: {r['native_after']}"
    assert not r["enabled_after_uninstall"]
    assert not list((tmp_path / "user" / "extensions" / "user_default").glob("shgrad*"))
    assert not error_lines(output), output


def test_installed_extension_enables_in_a_new_session(ext_zip, tmp_path):
    """Install once (not enabled); a later Blender session finds it and can enable it."""
    install = f'''
    R["install"] = sorted(bpy.ops.extensions.package_install_files(
        filepath={str(ext_zip)!r}, repo="user_default", enable_on_install=False))
    R["enabled"] = enabled({PKG!r})
    done()
    '''
    r1, out1 = run_scenario(install, tmp_path / "user", tmp_path)
    assert r1["install"] == ["FINISHED"] and not r1["enabled"], out1
    later = f'''
    R["enable"] = sorted(bpy.ops.preferences.addon_enable(module={PKG!r}))
    R["enabled"] = enabled({PKG!r})
    R["ext_site"] = EXT_SITE
    R.update(use_package({PKG!r}))
    done()
    '''
    r2, out2 = run_scenario(later, tmp_path / "user", tmp_path)
    assert r2["enable"] == ["FINISHED"] and r2["enabled"], out2
    assert Path(r2["native_file"]).resolve().parent == Path(r2["ext_site"]).resolve()
    assert r2["import_failures"] == {} and r2["absolute_imports"] == []
    assert not error_lines(out1 + out2), out1 + out2


def test_dev_repository_runs_the_checkout(tmp_path):
    """tools/dev_install.py: a local repository whose package links back to this checkout."""
    repo_dir = dev_install.make_dev_repo(tmp_path / "dev_repo")
    module = f"bl_ext.{dev_install.REPO_MODULE}.{dev_install.PKG_ID}"
    body = f'''
    import sys
    sys.path.insert(0, {str(ROOT / "tools")!r})
    import dev_install
    R["module"] = dev_install.register_in_blender(__import__("pathlib").Path({str(repo_dir)!r}), save=False)
    R["enabled"] = enabled({module!r})
    R["init_file"] = os.path.realpath(sys.modules[{module!r}].__file__)
    R["ext_site"] = EXT_SITE
    R.update(use_package({module!r}))
    done()
    '''
    r, output = run_scenario(body, tmp_path / "user", tmp_path)
    assert r["module"] == module and r["enabled"], output
    assert r["init_file"] == str((ROOT / "shgrad_addon" / "__init__.py").resolve())
    assert Path(r["native_file"]).resolve().parent == Path(r["ext_site"]).resolve()
    assert r["import_failures"] == {} and r["absolute_imports"] == []
    assert not error_lines(output), output
