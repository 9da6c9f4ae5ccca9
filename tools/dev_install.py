"""Run shgrad in Blender straight from this checkout (a local extension repository).

    .venv/bin/python tools/dev_install.py [--dir build/dev_repo] [--copy]

makes DIR/shgrad/ look like an installed extension: links to blender_manifest.toml, to
each entry of shgrad_addon/ and wheels/ -> build/wheels/. Edits in the checkout are then
live (restart Blender or disable/enable the add-on to reload). Rerun it after adding a
top-level file or folder to shgrad_addon/. `--copy` copies instead of linking (a snapshot).

Then register DIR as a local repository, once:

- in Blender: Preferences -> Get Extensions -> Repositories (the drop-down at the top
  right) -> "+" -> Add Local Repository, Custom Directory = DIR, then enable "shgrad"
  in Preferences -> Add-ons; or
- from a script running inside Blender or the bpy module (`--register` does this, and
  saves the preferences so that it persists):

      repo = bpy.context.preferences.extensions.repos.new(
          name="shgrad dev", module="shgrad_dev", custom_directory=DIR, source='USER')
      bpy.ops.preferences.addon_enable(module="bl_ext.shgrad_dev.shgrad")

  e.g. `blender -b --python tools/dev_install.py -- --register`. (The bpy Python module
  starts from factory preferences every time, so there it lasts for one process only.)

Blender unpacks the native wheel into its extensions' site-packages when it enables the
add-on, as for a zip install.
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "shgrad_addon"
MANIFEST = ROOT / "blender_manifest.toml"
WHEEL_DIR = ROOT / "build" / "wheels"
PKG_ID = "shgrad"
REPO_MODULE = "shgrad_dev"
SKIP = ("__pycache__",)


def make_dev_repo(repo_dir: str | os.PathLike = ROOT / "build" / "dev_repo", *, copy: bool = False) -> Path:
    """Creates (or refreshes) repo_dir/shgrad; returns repo_dir."""
    repo_dir = Path(repo_dir).resolve()
    pkg = repo_dir / PKG_ID
    if pkg.is_symlink() or pkg.is_file():
        pkg.unlink()
    elif pkg.exists():
        shutil.rmtree(pkg)
    pkg.mkdir(parents=True)

    sources = [(MANIFEST, pkg / MANIFEST.name), (WHEEL_DIR, pkg / "wheels")]
    sources += [(entry, pkg / entry.name) for entry in sorted(PACKAGE.iterdir())
                if entry.name not in SKIP and not entry.name.startswith(".")]
    for src, dst in sources:
        if copy:
            if src.is_dir():
                shutil.copytree(src, dst, ignore=shutil.ignore_patterns(*SKIP, "*.pyc"))
            else:
                shutil.copy2(src, dst)
        else:
            dst.symlink_to(src, target_is_directory=src.is_dir())
    if not any(WHEEL_DIR.glob("shgrad_native-*.whl")):
        print(f"dev_install: warning: no native wheel in {WHEEL_DIR}: run `bash scripts/setup.sh`",
              file=sys.stderr)
    return repo_dir


def register_in_blender(repo_dir: Path, *, save: bool = True) -> str:
    """Adds repo_dir as a local repository and enables shgrad (inside Blender / bpy)."""
    import bpy

    prefs = bpy.context.preferences
    repo = next((r for r in prefs.extensions.repos if r.module == REPO_MODULE), None)
    if repo is None:
        repo = prefs.extensions.repos.new(name="shgrad dev", module=REPO_MODULE,
                                          custom_directory=str(repo_dir), source='USER')
    elif Path(repo.directory).resolve() != repo_dir:
        repo.use_custom_directory = True
        repo.custom_directory = str(repo_dir)
    module = f"bl_ext.{REPO_MODULE}.{PKG_ID}"
    result = bpy.ops.preferences.addon_enable(module=module)
    if result != {'FINISHED'}:
        raise RuntimeError(f"enabling {module} failed: {result}")
    if save:
        bpy.ops.wm.save_userpref()
    return module


def main(argv: list[str] | None = None) -> int:
    if argv is None:  # inside Blender, our arguments follow "--"
        argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dir", default=str(ROOT / "build" / "dev_repo"),
                        help="the local repository folder (default: build/dev_repo)")
    parser.add_argument("--copy", action="store_true", help="copy files instead of linking them")
    parser.add_argument("--register", action="store_true",
                        help="also add the repository to Blender's preferences, enable shgrad and save "
                             "the preferences (run inside Blender: blender -b --python tools/dev_install.py "
                             "-- --register)")
    args = parser.parse_args(argv)
    repo_dir = make_dev_repo(args.dir, copy=args.copy)
    print(f"dev_install: local extension repository ready: {repo_dir} (package {repo_dir / PKG_ID})")
    if args.register:
        module = register_in_blender(repo_dir)
        print(f"dev_install: enabled {module}; preferences saved")
    else:
        print("dev_install: add it in Blender: Preferences -> Get Extensions -> Repositories -> + -> "
              f"Add Local Repository, directory {repo_dir}; then enable shgrad under Add-ons")
    return 0


if __name__ == "__main__":
    sys.exit(main())
