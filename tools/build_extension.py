"""Build the Blender extension zips (``make build``): one per platform and Blender Python.

Blender 4.2-5.0 run Python 3.11 and Blender 5.1+ Python 3.13, and an extension bundles the wheels of
one interpreter, so every platform gets two zips with their own ``blender_version_min/max``:

    dist/volfmaps-0.1.0-blender4.2-linux_x64.zip     (cp311 wheels, Blender 4.2 .. 5.0)
    dist/volfmaps-0.1.0-blender5.1-linux_x64.zip     (cp313 wheels, Blender 5.1 and later)
    ... windows_x64, macos_arm64

Wheels (scipy, pytetwild, fast-simplification, lapx, threadpoolctl; never numpy, which Blender ships) come
from PyPI with ``pip download --only-binary``. Each zip is built and then validated with Blender's own
``blender_ext.py`` from the bpy wheel of the running interpreter.

    python tools/build_extension.py [--platforms linux-x64 ...] [--variants 4.2 5.1] [--out dist]
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

VARIANTS = {
    # Blender 4.5 ships numpy 1.26: scipy 1.15 is the newest that supports it with cp311 wheels
    "4.2": {"python": "3.11", "min": "4.2.0", "max": "5.1.0", "scipy": "1.15.3"},
    "5.1": {"python": "3.13", "min": "5.1.0", "max": None, "scipy": "1.16.3"},
}
PLATFORMS = {
    "linux-x64": ["manylinux_2_17_x86_64", "manylinux2014_x86_64", "manylinux_2_28_x86_64"],
    "windows-x64": ["win_amd64"],
    "macos-arm64": ["macosx_15_0_arm64", "macosx_11_0_arm64"],  # pytetwild 0.4.2: macOS 15 arm64 wheels only
}
PURE = ["threadpoolctl==3.6.0"]
COMPILED = ["pytetwild==0.4.2", "fast-simplification==0.2.0", "lapx==0.11.1"]
SOURCES = ["__init__.py", "blender_manifest.toml", "core", "volfmaps_addon"]


def blender_ext() -> Path:
    """Blender's extension tool inside the bpy wheel of this interpreter."""
    import bpy

    path = Path(bpy.utils.system_resource("SCRIPTS")) / "addons_core" / "bl_pkg" / "cli" / "blender_ext.py"
    if not path.is_file():
        sys.exit(f"blender_ext.py not found in the bpy wheel at {path}")
    return path


def download(variant: dict, platform: str, dest: Path) -> list[Path]:
    """pip download the wheels of one Python version and platform into ``dest``."""
    dest.mkdir(parents=True, exist_ok=True)
    tags = [a for tag in PLATFORMS[platform] for a in ("--platform", tag)]
    before = set(dest.glob("*.whl"))
    cmd = [sys.executable, "-m", "pip", "download", "-q", "--only-binary=:all:", "--no-deps",
           "--python-version", variant["python"], "--implementation", "cp", *tags, "-d", str(dest),
           f"scipy=={variant['scipy']}", *COMPILED]
    subprocess.run(cmd, check=True)
    subprocess.run([sys.executable, "-m", "pip", "download", "-q", "--no-deps", "-d", str(dest), *PURE],
                   check=True)
    return sorted(set(dest.glob("*.whl")) - before) or sorted(dest.glob("*.whl"))


def manifest(variant: dict, platforms: list[str], wheels: list[Path]) -> str:
    text = (ROOT / "blender_manifest.toml").read_text()
    text = re.sub(r'blender_version_min = "[^"]*"', f'blender_version_min = "{variant["min"]}"', text)
    if variant["max"]:
        text = text.replace(f'blender_version_min = "{variant["min"]}"',
                            f'blender_version_min = "{variant["min"]}"\nblender_version_max = "{variant["max"]}"')
    wheel_list = ",\n  ".join(f'"./wheels/{w.name}"' for w in wheels)
    text = re.sub(r"wheels = \[\]", f"wheels = [\n  {wheel_list},\n]", text)
    plat = ", ".join(f'"{p}"' for p in platforms)
    return text.replace("\n[build]", f"\nplatforms = [{plat}]\n\n[build]")


def build(variant_name: str, platforms: list[str], out: Path, tool: Path) -> list[Path]:
    variant = VARIANTS[variant_name]
    with tempfile.TemporaryDirectory(prefix="volfmaps_build_") as tmp:
        stage = Path(tmp) / "volfmaps"
        stage.mkdir()
        for name in SOURCES:
            src = ROOT / name
            if src.is_dir():
                shutil.copytree(src, stage / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
            else:
                shutil.copy2(src, stage / name)
        wheels: list[Path] = []
        for platform in platforms:
            wheels += download(variant, platform, stage / "wheels")
        wheels = sorted(set(wheels))
        (stage / "blender_manifest.toml").write_text(manifest(variant, platforms, wheels))
        built = Path(tmp) / "built"
        built.mkdir()
        subprocess.run([sys.executable, str(tool), "build", "--source-dir", str(stage), "--output-dir",
                        str(built), "--split-platforms"], check=True)
        out.mkdir(parents=True, exist_ok=True)
        results = []
        for zip_path in sorted(built.glob("*.zip")):
            subprocess.run([sys.executable, str(tool), "validate", str(zip_path)], check=True)
            name = zip_path.name.replace("volfmaps-0.1.0-", f"volfmaps-0.1.0-blender{variant_name}-")
            target = out / name
            shutil.move(str(zip_path), target)
            results.append(target)
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--platforms", nargs="+", default=list(PLATFORMS), choices=list(PLATFORMS))
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--out", default=str(ROOT / "dist"))
    args = parser.parse_args()
    tool = blender_ext()
    for v in args.variants:
        for path in build(v, args.platforms, Path(args.out), tool):
            print(f"built and validated {path} ({path.stat().st_size / 1e6:.1f} MB)")


if __name__ == "__main__":
    main()
