import subprocess
import sys
from pathlib import Path

from support import ASSETS, REPO, run_bpy

BL_EXT = (
    Path(sys.prefix)
    / "lib"
    / "python3.11"
    / "site-packages"
    / "bpy"
    / "5.0"
    / "scripts"
    / "addons_core"
    / "bl_pkg"
    / "cli"
    / "blender_ext.py"
)


def test_extension_builds_validates_installs_and_imports(tmp_path):
    out = tmp_path / "dist"
    out.mkdir()
    build = subprocess.run(
        [sys.executable, str(BL_EXT), "build", "--source-dir", str(REPO), "--output-dir", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert build.returncode == 0, build.stdout + build.stderr
    (zip_path,) = out.glob("*.zip")
    check = subprocess.run(
        [sys.executable, str(BL_EXT), "validate", str(zip_path)], capture_output=True, text=True, timeout=300
    )
    assert check.returncode == 0, check.stdout + check.stderr
    import zipfile

    names = zipfile.ZipFile(zip_path).namelist()
    assert "blender_manifest.toml" in names and "pipeline/motion/acclaim.py" in names
    assert not any(n.startswith(("tests/", ".venv/", "assets/", ".git/")) for n in names)
    result = run_bpy(
        f"""
import sys
bpy.ops.extensions.package_install_files(filepath={str(zip_path)!r}, repo='user_default', enable_on_install=True)
modules = [m for m in sys.modules if m.startswith('bl_ext.') and m.endswith('.blender_addon')]
bpy.ops.import_anim.acclaim(filepath={str(ASSETS / "cmu" / "02_01.amc")!r})
emit({{"modules": modules, "armature": bpy.context.active_object.type,
      "panel": hasattr(bpy.types, "MOCAP_PT_main")}})
""",
        env={"BLENDER_USER_RESOURCES": str(tmp_path / "user")},
    )
    assert result["modules"] == ["bl_ext.user_default.silhouette_mocap.blender_addon"]
    assert result["armature"] == "ARMATURE" and result["panel"]


def test_a_checkout_whose_folder_is_not_an_identifier_still_runs_its_tests(tmp_path):
    # pytest imports the checkout's own __init__.py (the extension's entry point) as a
    # plain module when the folder's name cannot be a package name, e.g. a clone named
    # after the project: it must not fail on its relative import
    checkout = tmp_path / "silhouette-mocap.v1"
    (checkout / "tests").mkdir(parents=True)
    for name in ("__init__.py", "pyproject.toml"):
        (checkout / name).write_bytes((REPO / name).read_bytes())
    (checkout / "blender_addon").symlink_to(REPO / "blender_addon", target_is_directory=True)
    (checkout / "tests" / "test_one.py").write_text("def test_one():\n    assert True\n")
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests"],
        cwd=checkout,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "1 passed" in proc.stdout
