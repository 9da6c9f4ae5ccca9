"""The bake options on both paths: every one is a panel property and a command-line flag with
the same default and range, the panel draws it, and a .blend's saved panel settings are what
the batch command bakes with unless its flags say otherwise."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

bpy = pytest.importorskip("bpy")
sys.path.insert(0, str(Path(__file__).resolve().parent))
import _coarse_scenes as S  # noqa: E402
import _ui_helpers as H  # noqa: E402

from shgrad_addon import cli  # noqa: E402
from shgrad_addon.core.settings import OPTIONS, BakeSettings  # noqa: E402


def _bake_parser():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    return sub.choices["bake"]


def test_every_bake_option_is_a_panel_property_and_a_flag_with_one_default_and_range():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    H.register_addon()
    props = bpy.context.scene.shgrad.bl_rna.properties
    flags = {a.dest: a for a in _bake_parser()._actions}
    drawn = H.draw_panel()
    assert len(OPTIONS) >= 6
    for o in OPTIONS:
        p = props[o.name]
        if o.kind is bool:
            assert p.type == 'BOOLEAN' and p.default == o.default, o.name
        else:
            assert p.type == ('INT' if o.kind is int else 'FLOAT'), o.name
            assert p.hard_min == pytest.approx(o.lo, rel=1e-6) and p.hard_max == pytest.approx(o.hi, rel=1e-6), o.name
            default = o.fixed_default if o.fixed_default is not None else o.default
            assert p.default == pytest.approx(default, rel=1e-6), o.name
        assert f"prop {o.name}" in drawn, o.name
        a = flags[o.name]
        assert a.option_strings[0] == o.flag and a.default is None, o.name   # unset: the file's panel value
    # the order's automatic value: the panel's Auto switch, the command line's missing --order
    assert props["order_mode"].default == 'AUTO' and BakeSettings().order is None
    # a value out of range is refused on both: the panel clamps, the command line names the option
    bpy.context.scene.shgrad.grid_detail = 3
    assert bpy.context.scene.shgrad.grid_detail == 4
    with pytest.raises(Exception, match="Grid Detail"):
        BakeSettings(grid_detail=3)


def test_a_files_panel_settings_are_what_the_batch_bakes_with_unless_a_flag_says_otherwise(tmp_path):
    S.floor_lights(resolution=(24, 18))
    H.register_addon()
    p = bpy.context.scene.shgrad
    p.order_mode, p.order, p.tolerance, p.grid_detail = 'FIXED', 4, 0.03, 12
    p.shadows, p.polygon_tolerance, p.exposure = True, 2e-3, -1.5
    blend = tmp_path / "set.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend), copy=True)

    r = S.bake(blend, tmp_path / "a", preview_samples=1)
    assert r["rc"] == 0, r["stderr"]
    assert r["report"]["settings"] == dict(order=4, tolerance=pytest.approx(0.03), grid_detail=12, shadows=True,
                                           polygon_tolerance=pytest.approx(2e-3), exposure=-1.5)
    plan = r["report"]["plans"][0]
    assert plan["order"] == 4 and max(plan["grid_shape"]) <= 12
    assert r["frame"]["shadows"]["rays"] > 0

    r = S.bake(blend, tmp_path / "b", preview_samples=1,
               extra=["--order", "5", "--no-shadows", "--grid-detail", "10", "--exposure", "0"])
    assert r["rc"] == 0, r["stderr"]
    s = r["report"]["settings"]
    assert (s["order"], s["shadows"], s["grid_detail"], s["exposure"]) == (5, False, 10, 0.0)
    assert s["tolerance"] == pytest.approx(0.03)              # not given: still the file's
    assert "shadows" not in r["frame"] and max(r["report"]["plans"][0]["grid_shape"]) <= 10

    r = S.bake(blend, tmp_path / "c", preview_samples=1, extra=["--grid-detail", "3"])
    assert r["rc"] == 2 and "Grid Detail (--grid-detail)" in r["stderr"], r["stderr"]

    # a panel switched to Fixed whose Bands were never touched bakes at the panel's default bands
    S.floor_lights(resolution=(24, 18))
    H.register_addon()
    bpy.context.scene.shgrad.order_mode = 'FIXED'
    fixed = tmp_path / "fixed.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(fixed), copy=True)
    r = S.bake(fixed, tmp_path / "d", preview_samples=1)
    assert r["rc"] == 0, r["stderr"]
    assert r["report"]["settings"]["order"] == bpy.context.scene.shgrad.order == 3
    assert r["report"]["plans"][0]["order"] == 3


def test_a_file_whose_panel_was_never_set_bakes_with_the_panels_defaults(tmp_path):
    S.floor_lights(resolution=(24, 18))
    blend = tmp_path / "plain.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend), copy=True)
    r = S.bake(blend, tmp_path / "out", preview_samples=1)
    assert r["rc"] == 0, r["stderr"]
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    from dataclasses import asdict
    assert report["settings"] == asdict(BakeSettings())


def test_the_demo_checks_its_options_as_the_bake_does(capsys):
    assert cli.main(["demo", "--tolerance", "0.9", "--lights", "4", "--receivers", "500"]) == 2
    err = capsys.readouterr().err
    assert "Tolerance (--tolerance) must be 0.0001..0.5, got 0.9" in err, err
    assert cli.main(["demo", "--order", "17", "--lights", "4", "--receivers", "500"]) == 2
    assert "Bands (--order) must be 1..16" in capsys.readouterr().err
