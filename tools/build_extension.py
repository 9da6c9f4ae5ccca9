"""Build the installable Blender extension zip: dist/shgrad-<version>.zip.

    .venv/bin/python tools/build_extension.py [--out dist/] [--no-build-wheel]

Blender wants the add-on's ``__init__.py`` next to ``blender_manifest.toml``, but in this
repository the package lives in ``shgrad_addon/``. So the zip is built from a temporary
staging folder that holds exactly

    blender_manifest.toml          (from the repository root)
    __init__.py, core/, ...        (the contents of shgrad_addon/, without caches)
    wheels/<native wheel>          (build/wheels/, made by scripts/setup.sh)

and Blender's own packaging tool (``blender_ext.py`` from the bpy wheel's bl_pkg add-on)
builds and then validates it. Tests, native sources, benchmarks, tools and caches never
reach the staging folder; the zip's file list is checked against it afterwards.

Also importable: ``build_extension(out_dir) -> Path`` (used by the tests).
"""
from __future__ import annotations

import argparse
import fcntl
import fnmatch
import importlib.util
import os
import shutil
import subprocess
import sys
import tempfile
import tomllib
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MANIFEST = ROOT / "blender_manifest.toml"
PACKAGE = ROOT / "shgrad_addon"
WHEEL_DIR = ROOT / "build" / "wheels"
NATIVE = ROOT / "native"

# Never copied out of shgrad_addon/ (matched against each file or folder name).
EXCLUDED_NAMES = ("__pycache__", "*.pyc", "*.pyo", ".*", "*.so", "*.o", "*.blend[1-9]", "*.zip")
# Top-level names that must never appear inside the zip, whatever the staging did.
FORBIDDEN_TOP = ("tests", "native", "bench", "tools", "scripts", "build", "dist", "out", ".ci", ".venv")


class BuildError(RuntimeError):
    """A build step failed; the message says what to do."""


def blender_ext_path() -> Path:
    """Blender's packaging CLI, from the installed bpy wheel (or $SHGRAD_BLENDER_EXT)."""
    override = os.environ.get("SHGRAD_BLENDER_EXT")
    if override:
        path = Path(override)
        if not path.is_file():
            raise BuildError(f"SHGRAD_BLENDER_EXT={override} is not a file")
        return path
    spec = importlib.util.find_spec("bpy")  # locates the package without importing it
    if spec is None or not spec.submodule_search_locations:
        raise BuildError("bpy is not installed in this Python; run `bash scripts/setup.sh` "
                         "and use .venv/bin/python")
    bpy_dir = Path(next(iter(spec.submodule_search_locations)))
    found = sorted(bpy_dir.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not found:
        raise BuildError(f"blender_ext.py not found under {bpy_dir}; is bpy complete?")
    return found[-1]


def read_manifest() -> dict:
    with open(MANIFEST, "rb") as fh:
        return tomllib.load(fh)


def _show(path: Path) -> str:
    """path relative to the repository when it is inside it (for messages)."""
    try:
        return str(path.relative_to(ROOT))
    except ValueError:
        return str(path)


def _excluded(name: str) -> bool:
    return any(fnmatch.fnmatch(name, pat) for pat in EXCLUDED_NAMES)


def _native_newer_than(wheel: Path) -> list[str]:
    """Native sources modified after the wheel was built (a stale wheel), if any."""
    if not NATIVE.is_dir():
        return []
    built = wheel.stat().st_mtime
    newer = []
    for path in NATIVE.rglob("*"):
        rel = path.relative_to(NATIVE)
        if rel.parts and rel.parts[0] in ("build", "dist") or any(p.endswith(".egg-info") or p == "__pycache__" for p in rel.parts):
            continue
        if path.is_file() and path.suffix not in (".so", ".o", ".pyc") and path.stat().st_mtime > built:
            newer.append(str(rel))
    return sorted(newer)


def ensure_wheel(filename: str, *, build_missing: bool = True, log=print) -> Path:
    """build/wheels/<filename>, building it (the same pip command as scripts/setup.sh) if missing."""
    wheel = WHEEL_DIR / filename
    others = sorted(p.name for p in WHEEL_DIR.glob("shgrad_native-*.whl")) if WHEEL_DIR.is_dir() else []
    if not wheel.is_file() and others:
        raise BuildError(
            f"blender_manifest.toml lists wheels/{filename} but build/wheels/ holds {', '.join(others)}: "
            "make the `wheels` entry in blender_manifest.toml name the wheel native/ builds"
        )
    if not wheel.is_file() and build_missing:
        log(f"build_extension: {_show(wheel)} missing; building it from native/")
        WHEEL_DIR.mkdir(parents=True, exist_ok=True)
        (ROOT / "build").mkdir(exist_ok=True)
        # scripts/setup.sh's lock: never build native/ while setup.sh does.
        with open(ROOT / "build" / ".setup.lock", "a") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            proc = subprocess.run(
                [sys.executable, "-m", "pip", "wheel", "-q", "--disable-pip-version-check",
                 "--no-build-isolation", "--no-deps", str(NATIVE), "-w", str(WHEEL_DIR)],
                cwd=ROOT, capture_output=True, text=True,
            )
        if proc.returncode != 0:
            raise BuildError("building the native wheel failed; run `bash scripts/setup.sh` and retry:\n"
                             + proc.stdout + proc.stderr)
    if not wheel.is_file():
        raise BuildError(f"native wheel {_show(wheel)} not found: run `bash scripts/setup.sh` "
                         "(it builds build/wheels/shgrad_native-*.whl), then build again")
    stale = _native_newer_than(wheel)
    if stale:
        log(f"build_extension: warning: native/ changed after {wheel.name} was built "
            f"({', '.join(stale[:3])}{', ...' if len(stale) > 3 else ''}); "
            "run `bash scripts/setup.sh` to rebuild it")
    return wheel


def _untracked_in_package() -> list[str]:
    """Files under shgrad_addon/ that git does not track (they would ship too)."""
    try:
        proc = subprocess.run(["git", "ls-files", "--others", "--exclude-standard", "--", str(PACKAGE)],
                              cwd=ROOT, capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return []
    return proc.stdout.split() if proc.returncode == 0 else []


def stage(stage_dir: Path, *, build_missing_wheel: bool = True, log=print) -> list[str]:
    """Fill stage_dir with the manifest, the package contents and the wheels.

    Returns the staged files' relative POSIX paths, sorted: exactly what the zip must hold.
    """
    manifest = read_manifest()
    shutil.copy2(MANIFEST, stage_dir / MANIFEST.name)
    untracked = _untracked_in_package()
    if untracked:
        log(f"build_extension: warning: shipping {len(untracked)} file(s) git does not track: "
            f"{', '.join(untracked[:5])}{', ...' if len(untracked) > 5 else ''}")

    def ignore(_dir, names):
        return [n for n in names if _excluded(n)]

    for entry in sorted(PACKAGE.iterdir()):
        if _excluded(entry.name):
            continue
        if entry.is_dir():
            shutil.copytree(entry, stage_dir / entry.name, ignore=ignore)
        else:
            shutil.copy2(entry, stage_dir / entry.name)

    for rel in manifest.get("wheels", []):
        rel_path = Path(rel)
        if rel_path.parts[:2] != (".", "wheels") and rel_path.parts[:1] != ("wheels",):
            raise BuildError(f"blender_manifest.toml: wheel {rel!r} must live under ./wheels/")
        wheel = ensure_wheel(rel_path.name, build_missing=build_missing_wheel, log=log)
        (stage_dir / "wheels").mkdir(exist_ok=True)
        shutil.copy2(wheel, stage_dir / "wheels" / wheel.name)

    return sorted(p.relative_to(stage_dir).as_posix() for p in stage_dir.rglob("*") if p.is_file())


def _run_blender_ext(args: list[str]) -> str:
    proc = subprocess.run([sys.executable, str(blender_ext_path()), *args],
                          capture_output=True, text=True)
    out = (proc.stdout + proc.stderr).strip()
    if proc.returncode != 0:
        raise BuildError(f"blender_ext.py {args[0]} failed (exit {proc.returncode}):\n{out}")
    return out


def check_zip(zip_path: Path, expected: list[str] | None = None) -> list[str]:
    """The zip's file list, after checking it holds what an installable shgrad needs and nothing else."""
    with zipfile.ZipFile(zip_path) as zf:
        names = sorted(n for n in zf.namelist() if not n.endswith("/"))
    problems = []
    for required in ("blender_manifest.toml", "__init__.py"):
        if required not in names:
            problems.append(f"missing {required}")
    if not any(n.startswith("wheels/shgrad_native-") and n.endswith(".whl") for n in names):
        problems.append("missing wheels/shgrad_native-*.whl")
    for n in names:
        parts = n.split("/")
        if parts[0] in FORBIDDEN_TOP and not n.startswith("wheels/"):
            problems.append(f"must not ship {n}")
        if any(_excluded(p) for p in parts):
            problems.append(f"cache or build artefact shipped: {n}")
    if expected is not None and names != expected:
        extra = sorted(set(names) - set(expected))
        lost = sorted(set(expected) - set(names))
        problems.append(f"zip differs from the staging folder: extra {extra}, missing {lost}")
    if problems:
        raise BuildError(f"{zip_path}: " + "; ".join(problems))
    return names


def build_extension(out_dir: str | os.PathLike = ROOT / "dist", *, build_missing_wheel: bool = True,
                    log=print) -> Path:
    """Stage, build with blender_ext.py, validate and check the zip; returns its path."""
    manifest = read_manifest()
    out_dir = Path(out_dir).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    zip_path = out_dir / f"{manifest['id']}-{manifest['version']}.zip"
    with tempfile.TemporaryDirectory(prefix="shgrad-ext-stage-") as tmp:
        stage_dir = Path(tmp) / manifest["id"]
        stage_dir.mkdir()
        expected = stage(stage_dir, build_missing_wheel=build_missing_wheel, log=log)
        _run_blender_ext(["validate", str(stage_dir)])
        # Blender names the zip <id>-<version>.zip itself (no platform suffix without
        # --split-platforms); asserted below so the name stays deterministic.
        _run_blender_ext(["build", "--source-dir", str(stage_dir), "--output-dir", str(out_dir)])
    if not zip_path.is_file():
        raise BuildError(f"blender_ext.py build did not write {zip_path}")
    _run_blender_ext(["validate", str(zip_path)])
    check_zip(zip_path, expected)
    return zip_path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default=str(ROOT / "dist"),
                        help="output folder for shgrad-<version>.zip (default: dist/ in the repository)")
    parser.add_argument("--no-build-wheel", action="store_true",
                        help="fail instead of building build/wheels/<native wheel> when it is missing")
    parser.add_argument("--list", action="store_true", help="also print the zip's file list")
    args = parser.parse_args(argv)
    try:
        zip_path = build_extension(args.out, build_missing_wheel=not args.no_build_wheel,
                                   log=lambda msg: print(msg, file=sys.stderr))
    except BuildError as exc:
        print(f"build_extension: error: {exc}", file=sys.stderr)
        return 1
    if args.list:
        with zipfile.ZipFile(zip_path) as zf:
            for info in zf.infolist():
                print(f"{info.file_size:10d}  {info.filename}", file=sys.stderr)
    print(zip_path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
