"""The native build is a wheel a Blender extension can ship: one abi3 wheel
(CPython >= 3.11) per platform, importable by every Python Blender 4.2-5.x
embeds (3.11 and 3.13), reporting its version and chosen SIMD path."""
from __future__ import annotations

import shutil
import subprocess
import zipfile
from pathlib import Path

import pytest
import shgrad_native

ROOT = Path(__file__).resolve().parents[2]
WHEELS = sorted((ROOT / "build" / "wheels").glob("shgrad_native-*.whl"))


def python313():
    """A working CPython 3.13 interpreter, if this machine has one (pyenv keeps it off PATH)."""
    cands = [shutil.which("python3.13")] + sorted(str(p) for p in Path.home().glob(".pyenv/versions/3.13*/bin/python3.13"))
    for c in filter(None, cands):
        try:
            if subprocess.run([c, "-c", "import sys; assert sys.version_info[:2] == (3, 13)"],
                              capture_output=True, timeout=30).returncode == 0:
                return c
        except OSError:
            continue
    return None


PY313 = python313()


def test_the_module_reports_its_version_and_simd_path():
    assert shgrad_native.__version__ == "0.1.0"
    assert shgrad_native.default_isa() in shgrad_native.available_isas()


@pytest.mark.skipif(not WHEELS, reason="no wheel built (run scripts/setup.sh)")
def test_the_wheel_is_tagged_abi3_for_cpython_311_and_up():
    wheel = WHEELS[-1]
    assert wheel.name.endswith("-cp311-abi3-linux_x86_64.whl"), wheel.name
    with zipfile.ZipFile(wheel) as zf:
        names = zf.namelist()
        meta = zf.read(next(n for n in names if n.endswith(".dist-info/WHEEL"))).decode()
    assert "Root-Is-Purelib: false" in meta and "Tag: cp311-abi3-linux_x86_64" in meta
    assert [n for n in names if n.endswith(".so")] == ["shgrad_native.abi3.so"]
    assert not [n for n in names if n.endswith((".c", ".h"))], "sources must not ship"


@pytest.mark.skipif(not WHEELS, reason="no wheel built (run scripts/setup.sh)")
@pytest.mark.skipif(PY313 is None, reason="no Python 3.13 on this machine")
def test_the_same_wheel_imports_and_computes_under_python_313(tmp_path):
    """Blender 5.1+ embeds Python 3.13: the limited API must make the 3.11 build load there."""
    with zipfile.ZipFile(WHEELS[-1]) as zf:
        zf.extractall(tmp_path)
    code = (
        "import sys, array; sys.path.insert(0, %r); import shgrad_native as n\n"
        "def arr(fmt, vals, shape): return memoryview(array.array(fmt, vals)).cast('B').cast(fmt, shape)\n"
        "ls = n.lightset_create(arr('d', [0,0,1, 0,1,0, 1,0,0], (3, 3)), array.array('i', [3]),\n"
        "                       arr('d', [1,1,1], (1, 3)), None)\n"
        "c = arr('d', [0.0] * 3, (1, 1, 3))\n"
        "n.eval(ls, arr('d', [0,0,0], (1, 3)), 1, c, None)\n"
        "print(sys.version_info[:2], c[0, 0, 0])\n" % str(tmp_path)
    )
    out = subprocess.run([PY313, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    # the octant triangle, wound to face the origin: L_00 = Y_00 * pi/2 (MATH.md 8.1)
    version, value = out.stdout.strip().rsplit(" ", 1)
    assert version == "(3, 13)"
    assert float(value) == pytest.approx(0.443113462726379, rel=1e-12)
