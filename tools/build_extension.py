"""Stage the Blender extension with its wheels, then build and validate the zip.

A stock Blender has numpy but none of the pipeline's other packages, and the extension
cannot install anything at run time, so the zip carries the whole run-time closure as
platform wheels that Blender itself installs (the manifest's ``wheels``). numpy is not
among them: Blender ships its own (1.26 with Python 3.11 in 5.0, the version the bpy
module pins too), and a second numpy in the extensions' site-packages, which come first on
``sys.path``, would replace it for Blender and every other add-on.

    python tools/build_extension.py [--stage build/extension] [--cache build/wheels] [--out dist]

The wheels are downloaded once into the cache folder (pip, from the configured index) and
reused. Blender's own ``blender_ext.py`` (inside the bpy module) builds and validates the zip.
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BL_EXT = Path(sys.prefix) / "lib" / "python3.11" / "site-packages" / "bpy" / "5.0" / "scripts"
BL_EXT = BL_EXT / "addons_core" / "bl_pkg" / "cli" / "blender_ext.py"

# Blender's name for the platform, and pip's tags of the wheels that run there (Blender 5.0
# for Linux needs glibc 2.28, so manylinux wheels up to 2.28).
PLATFORMS = {
    "linux-x64": ("manylinux_2_28_x86_64", "manylinux_2_27_x86_64", "manylinux_2_24_x86_64", "manylinux2014_x86_64")
}
PYTHON_VERSION = "3.11"

# Pinned in requirements.txt: the pipeline's own run-time imports. matplotlib is there
# because mediapipe's solutions package imports matplotlib.pyplot when the person
# segmenter loads.
DIRECT = [
    "scipy",
    "scikit-learn",
    "opencv-python-headless",
    "scikit-image",
    "fast-simplification",
    "matplotlib",
    "absl-py",
    "attrs",
    "flatbuffers",
    "protobuf",
]
# mediapipe's wheel asks for opencv-contrib-python and other packages the segmenter never
# loads (jax, sounddevice); its wheel alone is bundled, as `make venv` installs it.
MEDIAPIPE = ("mediapipe", "0.10.14")
# What the packages above depend on, at the versions the project's .venv resolves to
# (pip resolves them from requirements.txt; numpy left out, see above).
TRANSITIVE = {
    "joblib": "1.6.0",
    "threadpoolctl": "3.8.0",
    "narwhals": "2.31.0",
    "cloudpickle": "3.1.3",
    "networkx": "3.6.1",
    "imageio": "2.38.2",
    "pillow": "13.0.0",
    "tifffile": "2026.3.3",
    "lazy-loader": "0.6",
    "packaging": "26.4",
    "contourpy": "1.3.3",
    "cycler": "0.12.1",
    "fonttools": "4.69.1",
    "kiwisolver": "1.5.1",
    "pyparsing": "3.3.4",
    "python-dateutil": "4.0.0",
    "tzdata": "2026.6",
}

# The template skeleton Build Actor fits when the dialog names none, at the same path as in
# the repository so that both find it alike.
TEMPLATE_ASF = Path("assets") / "cmu" / "02.asf"
TEMPLATE_NOTE = """\
# The default template skeleton

`02.asf` is subject 02's skeleton from the CMU Graphics Lab Motion Capture Database
(Acclaim ASF), copied unchanged. Free for research and commercial use. "The data used in
this project was obtained from mocap.cs.cmu.edu. The database was created with funding from
NSF EIA-0196217."
"""


def pins(requirements: Path) -> dict[str, str]:
    found = {}
    for line in requirements.read_text().splitlines():
        m = re.match(r"\s*([A-Za-z0-9_.\-]+)==([^\s#;]+)", line)
        if m:
            found[_norm(m.group(1))] = m.group(2)
    return found


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def wanted() -> list[tuple[str, str]]:
    pinned = pins(REPO / "requirements.txt")
    missing = [n for n in DIRECT if _norm(n) not in pinned]
    if missing:
        raise SystemExit(f"error: requirements.txt pins no version of {', '.join(missing)}")
    return [(n, pinned[_norm(n)]) for n in DIRECT] + [MEDIAPIPE] + sorted(TRANSITIVE.items())


def _wheel_for(cache: Path, name: str, version: str) -> Path | None:
    stem = re.sub(r"[-_.]+", "_", name).lower()
    for path in sorted(cache.glob("*.whl")):
        dist, ver = path.name.split("-")[:2]
        if dist.lower().replace(".", "_") == stem and ver == version:
            return path
    return None


def download(cache: Path, tags: tuple[str, ...]) -> list[Path]:
    """The wheels for one platform (pip's tags for it), downloaded into ``cache`` unless already there."""
    cache.mkdir(parents=True, exist_ok=True)
    specs = wanted()
    todo = [f"{n}=={v}" for n, v in specs if _wheel_for(cache, n, v) is None]
    if todo:
        cmd = [sys.executable, "-m", "pip", "download", "--quiet", "--no-deps", "--only-binary=:all:"]
        cmd += [arg for tag in tags for arg in ("--platform", tag)]
        cmd += ["--python-version", PYTHON_VERSION, "--implementation", "cp"]
        if subprocess.run([*cmd, "--dest", str(cache), *todo]).returncode != 0:
            raise SystemExit(f"error: pip could not download the wheels for {tags[0]} into {cache}")
    wheels = [_wheel_for(cache, n, v) for n, v in specs]
    missing = [f"{n}=={v}" for (n, v), w in zip(specs, wheels) if w is None]
    if missing:
        raise SystemExit(f"error: {cache}: no wheel of {', '.join(missing)} after pip download")
    return wheels


def _manifest(source: str, wheels: list[str], platforms: list[str]) -> str:
    """The top-level manifest with ``wheels`` and ``platforms``, and a [build] table that
    keeps the staged template (the repository's own excludes all of assets/)."""
    head, tables = re.split(r"(?m)^(?=\[)", source, maxsplit=1)
    tables = re.sub(r"(?ms)^\[build\].*?(?=^\[|\Z)", "", tables)
    lists = "".join(
        f"{key} = [\n" + "".join(f'  "{v}",\n' for v in values) + "]\n"
        for key, values in (("platforms", platforms), ("wheels", wheels))
    )
    build = '[build]\npaths_exclude_pattern = ["__pycache__/", ".*"]\n'
    return head.rstrip() + "\n\n" + lists + "\n" + tables.rstrip() + "\n\n" + build


def stage(folder: Path, cache: Path) -> Path:
    """Lay the extension out in ``folder`` (made anew: it is a build folder of its own)."""
    marker = folder / ".staged-extension"
    if folder.exists():
        if not marker.exists():
            raise SystemExit(f"error: {folder}: exists and was not staged by this script; choose another --stage")
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    marker.write_text("made by tools/build_extension.py\n")
    shutil.copy2(REPO / "__init__.py", folder / "__init__.py")
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for package in ("blender_addon", "pipeline"):
        shutil.copytree(REPO / package, folder / package, ignore=ignore)
    (folder / TEMPLATE_ASF.parent).mkdir(parents=True)
    shutil.copy2(REPO / TEMPLATE_ASF, folder / TEMPLATE_ASF)
    (folder / TEMPLATE_ASF.parent / "ATTRIBUTION.md").write_text(TEMPLATE_NOTE)
    (folder / "wheels").mkdir()
    names = []
    for tags in PLATFORMS.values():
        for wheel in download(cache, tags):
            if wheel.name not in names:
                shutil.copy2(wheel, folder / "wheels" / wheel.name)
                names.append(wheel.name)
    manifest = _manifest(
        (REPO / "blender_manifest.toml").read_text(), [f"./wheels/{n}" for n in names], list(PLATFORMS)
    )
    (folder / "blender_manifest.toml").write_text(manifest)
    return folder


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stage", type=Path, default=REPO / "build" / "extension")
    parser.add_argument("--cache", type=Path, default=REPO / "build" / "wheels")
    parser.add_argument("--out", type=Path, default=REPO / "dist")
    args = parser.parse_args(argv)
    folder = stage(args.stage, args.cache)
    args.out.mkdir(parents=True, exist_ok=True)
    for old in args.out.glob("silhouette_mocap-*.zip"):
        old.unlink()  # an earlier build of this same script; the folder is the build's own
    subprocess.run(
        [sys.executable, str(BL_EXT), "build", "--source-dir", str(folder), "--output-dir", str(args.out)], check=True
    )
    for zip_path in sorted(args.out.glob("silhouette_mocap-*.zip")):
        subprocess.run([sys.executable, str(BL_EXT), "validate", str(zip_path)], check=True)
        print(f"{zip_path} ({zip_path.stat().st_size / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
