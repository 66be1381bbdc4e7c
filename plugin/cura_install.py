"""`stl2gcode install-cura-plugin`: put the Cura plugin where Cura finds it, or build a .curapackage.

    stl2gcode install-cura-plugin [--cura-version 4.13] [--cura-dir DIR] [--command PATH]
    stl2gcode install-cura-plugin --package OUT.curapackage

Installing copies plugin/cura/StlToGcodeHoles/ to <cura-dir>/plugins/StlToGcodeHoles/ (cura-dir
defaults to ~/.local/share/cura/<version>, or $XDG_DATA_HOME/cura/<version>), copies the
post-processing script HoleAwareLayers.py to <cura-dir>/scripts/, and records the absolute path of the
running stl2gcode executable in StlToGcodeHoles/stl2gcode_config.json, so the plugin finds the
command even when Cura's PATH does not contain it. The plugin itself never imports stl2gcode; it
carries a copy of the flavour table gcodegen/gcode/flavors.py (standard library only) as flavors.py.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import shutil
import sys
import zipfile
from pathlib import Path

from holeopt.errors import UserError

PLUGIN_ID = "StlToGcodeHoles"
SOURCE = Path(__file__).resolve().parent / "cura" / PLUGIN_ID
CONFIG_NAME = "stl2gcode_config.json"
SCRIPT_NAME = "HoleAwareLayers.py"
_SKIP = ("__pycache__", ".pyc", CONFIG_NAME)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--cura-version", default="4.13", help="Cura's data folder version, e.g. 4.13 or 5.7 (default 4.13)")
    parser.add_argument("--cura-dir", default=None, metavar="DIR",
                        help="Cura's data folder (default ~/.local/share/cura/VERSION)")
    parser.add_argument("--command", default=None, metavar="PATH",
                        help="stl2gcode executable to record (default: the one running now)")
    parser.add_argument("--package", default=None, metavar="OUT.curapackage",
                        help="build a .curapackage (Cura Marketplace format) instead of installing")


#: files from outside the plugin folder that the plugin needs, (source, name in the plugin folder):
#: the flavour table (settings.py maps Cura's machine_gcode_flavor through it; it imports nothing of ours)
SHARED_FILES = ((Path(__file__).resolve().parents[1] / "gcodegen" / "gcode" / "flavors.py", "flavors.py"),)


def plugin_files() -> list[tuple[Path, str]]:
    """(file, its path in the installed plugin folder) of the plugin: the plugin folder's sources and
    plugin.json (no caches or local config) and SHARED_FILES, sorted by that path."""
    if not (SOURCE / "plugin.json").is_file():
        raise UserError(f"the Cura plugin sources are missing at {SOURCE}; reinstall stl2gcode")
    own = [(p, p.relative_to(SOURCE).as_posix()) for p in SOURCE.rglob("*")
           if p.is_file() and not any(s in p.as_posix() for s in _SKIP)]
    return sorted(own + list(SHARED_FILES), key=lambda f: f[1])


def current_command() -> str:
    """Absolute path of the stl2gcode executable that is running (or the one on PATH, or the venv's)."""
    argv0 = Path(sys.argv[0]) if sys.argv and sys.argv[0] else None
    if argv0 is not None and argv0.name == "stl2gcode" and argv0.exists():
        return str(argv0.resolve() if not argv0.is_symlink() else argv0.absolute())
    venv = Path(sys.executable).parent / "stl2gcode"
    if venv.exists():
        return str(venv.absolute())
    found = shutil.which("stl2gcode")
    return str(Path(found).absolute()) if found else ""


def cura_data_dir(version: str, override: str | None = None) -> Path:
    if override:
        return Path(override).expanduser()
    base = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "cura" / version


def _config_text(command: str) -> str:
    return json.dumps({"command": command, "installed_by": "stl2gcode install-cura-plugin"}, indent=1) + "\n"


def install(cura_dir: Path, command: str) -> Path:
    """Copy the plugin (and its post-processing script) into cura_dir; return the plugin folder."""
    files = plugin_files()
    target = cura_dir / "plugins" / PLUGIN_ID
    staging = cura_dir / "plugins" / f".{PLUGIN_ID}.tmp"
    if staging.exists():
        shutil.rmtree(staging)
    staging.mkdir(parents=True)
    for f, name in files:
        dst = staging / name
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(f, dst)
    (staging / CONFIG_NAME).write_text(_config_text(command), encoding="utf-8")
    if target.exists():
        shutil.rmtree(target)
    staging.rename(target)
    scripts = cura_dir / "scripts"
    scripts.mkdir(parents=True, exist_ok=True)
    tmp = scripts / (SCRIPT_NAME + ".tmp")
    shutil.copyfile(SOURCE / SCRIPT_NAME, tmp)
    os.replace(tmp, scripts / SCRIPT_NAME)
    return target


def build_package(out: Path, command: str = "") -> Path:
    """A .curapackage: zip with package.json and files/plugins/<PluginId>/… (config only if command)."""
    meta = json.loads((SOURCE / "plugin.json").read_text(encoding="utf-8"))
    package = {
        "package_id": PLUGIN_ID,
        "package_type": "plugin",
        "display_name": meta["name"],
        "description": meta["description"],
        "package_version": meta["version"],
        "sdk_version": meta["supported_sdk_versions"][0],
        "sdk_version_semver": meta["supported_sdk_versions"][0],
        "supported_sdk_versions": meta["supported_sdk_versions"],
        "website": "",
        "author": {"author_id": "stl2gcode", "display_name": meta["author"]},
    }
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        def add(name: str, data: bytes) -> None:
            info = zipfile.ZipInfo(name, date_time=(2024, 1, 1, 0, 0, 0))  # same inputs → same bytes
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            z.writestr(info, data)

        add("package.json", (json.dumps(package, indent=1) + "\n").encode())
        for f, name in plugin_files():
            add(f"files/plugins/{PLUGIN_ID}/{name}", f.read_bytes())
        if command:
            add(f"files/plugins/{PLUGIN_ID}/{CONFIG_NAME}", _config_text(command).encode())
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_bytes(buf.getvalue())
    os.replace(tmp, out)
    return out


def run_install(args) -> int:
    command = args.command or current_command()
    if args.command:
        command = str(Path(args.command).expanduser().absolute())
        if not os.access(command, os.X_OK):
            raise UserError(f"--command {args.command}: not an executable file")
    if args.package:
        out = build_package(Path(args.package), command if args.command else "")
        print(f"wrote {out} (install it by dragging it onto Cura's window)")
        return 0
    target = install(cura_data_dir(args.cura_version, args.cura_dir), command)
    print(f"installed the Cura plugin in {target}")
    print(f"post-processing script: {target.parent.parent / 'scripts' / SCRIPT_NAME}")
    print(f"stl2gcode command: {command or 'not found; set it in Cura: Extensions > stl2gcode > Set stl2gcode command'}")
    print("restart Cura; the tools are under Extensions > stl2gcode (hole-aware)")
    return 0


def main(argv: list[str] | None = None) -> int:  # for `python -m plugin.cura_install`
    parser = argparse.ArgumentParser(prog="stl2gcode install-cura-plugin")
    add_arguments(parser)
    try:
        return run_install(parser.parse_args(argv))
    except UserError as exc:
        print(f"stl2gcode: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
