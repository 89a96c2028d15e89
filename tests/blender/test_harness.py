import pytest
from support import run_bpy


def test_addon_registers_and_unregisters_in_real_bpy():
    result = run_bpy("""
import blender_addon
blender_addon.register()
registered = hasattr(bpy.types, "MOCAP_PT_main")
blender_addon.unregister()
emit({"version": bpy.app.version_string, "registered": registered,
      "after": hasattr(bpy.types, "MOCAP_PT_main")})
""")
    assert result["version"].startswith("5.0")
    assert result["registered"] is True
    assert result["after"] is False


def test_bpy_crash_fails_only_its_test():
    with pytest.raises(pytest.fail.Exception, match="exited with"):
        run_bpy("import os\nos.abort()")
