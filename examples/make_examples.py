"""Write the bundled example part and its requirements file.

    python examples/make_examples.py [OUT_DIR]

writes OUT_DIR/bracket.stl (binary STL, default OUT_DIR = this folder) and
OUT_DIR/bracket_requirements.toml. The part is built in code with manifold3d (a test-only
dependency: pip install -e '.[test]') by `tests.fixtures.parts.bracket`, whose docstring gives its
dimensions and holes: a 60 x 40 x 30 mm L-bracket with a Ø22 bearing seat (and Ø10 relief), a Ø8
shaft bore through the upright, two M4 and two M3 clearance holes. The requirements file names the
bearing seat and the shaft bore as more important than the screw holes.

Deterministic: the same version of this script and manifold3d writes the same bytes every run. The
STL's header names the manifold3d version that wrote it (another version may tessellate the part a
little differently); the bundled file is written with the version pinned in constraints.txt.
"""

from __future__ import annotations

import sys
from importlib.metadata import version
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from holeopt.fileio import atomic_write_text  # noqa: E402
from holeopt.mesh import save_stl  # noqa: E402
from tests.fixtures.parts import bracket, bracket_requirements  # noqa: E402


def header() -> str:
    """The bundled STL's 80-byte header text: the part and the manifold3d version that built it."""
    return f"stl2gcode example bracket, built with manifold3d {version('manifold3d')}"


def write_examples(out_dir: str | Path = HERE) -> list[Path]:
    """Write bracket.stl and bracket_requirements.toml into `out_dir`; returns their paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    stl_path = out_dir / "bracket.stl"
    toml_path = out_dir / "bracket_requirements.toml"
    save_stl(stl_path, bracket().triangles, header=header())
    atomic_write_text(toml_path, bracket_requirements())
    return [stl_path, toml_path]


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    for path in write_examples(argv[0] if argv else HERE):
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
