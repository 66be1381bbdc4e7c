"""Per-hole rows of `stl2gcode PART.stl -o OUT.gcode --summary RUN.json`: what each hole got in the
G-code written — its layer heights, and its error and pin measured on the digital twin of that file —
beside the paper's model of the same hole at the chosen orientation and as shipped.

The measured baselines (uniform layers, the part as shipped) take two more slicing runs: `stl2gcode
report` makes them (its "Hole fidelity per hole" table).
"""

from __future__ import annotations

import numpy as np


def printed_holes(doc: dict, gcode_path: str, stl_path: str) -> list[dict]:
    """Rows for the summary's ``printed_holes``: per hole of `doc` (the --summary document of the run that
    wrote `gcode_path`), its tilt from vertical in the print (°), printed layer heights over it (mm),
    twin error (mm³: material in the hole + open wall void), sealed voids, pin Ø (mm), the STL's faceting
    floor (mm³), and the analysis' model VE at the chosen orientation and as shipped (mm³)."""
    from holeopt.mesh import load_stl
    from twin import faceting_floor, holes_from_summary, measure_holes, read_gcode_file, reconstruct

    if not doc.get("holes"):
        return []
    mesh = load_stl(stl_path)
    holes = holes_from_summary(doc, mesh.vertices)
    axes = holes["axes"] / np.linalg.norm(holes["axes"], axis=1, keepdims=True)
    reach = holes["diameters"] / 2.0 + 1.0
    half = np.abs(axes) * holes["depths"][:, None] / 2.0 + reach[:, None]
    solid = reconstruct(read_gcode_file(gcode_path), np.concatenate([holes["centers"] - half, holes["centers"] + half], axis=1))
    triangles = mesh.vertices[mesh.faces]
    floors = [faceting_floor(triangles, h["center"], h["axis"], h["diameter"], h["depth"]) for h in doc["holes"]]
    measured = measure_holes(solid, holes["centers"], axes, holes["diameters"], holes["depths"], holes["names"], holes["ve"],
                             floors=floors)

    def r(v, digits=4):
        return None if v is None or not np.isfinite(v) else round(float(v), digits) + 0.0

    return [{
        "name": f.name, "diameter": r(f.diameter), "tilt_deg": r(f.tilt_deg, 2),
        "layer_min": r(f.layer_min), "layer_max": r(f.layer_max),
        "error": r(f.vol_error, 6), "sealed": r(f.vol_sealed, 6), "pin_diameter": r(f.pin_diameter), "floor": r(f.floor, 6),
        "ve_model": r(h.get("ve"), 6), "ve_model_as_shipped": r(h.get("ve_original"), 6),
    } for f, h in zip(measured, doc["holes"])]


def format_printed_holes(rows: list[dict]) -> list[str]:
    """Console lines of the rows (one per hole)."""
    from twin import format_layer_range

    out = []
    for r in rows:
        h = format_layer_range(r["layer_min"], r["layer_max"])
        model = "" if r["ve_model"] is None else f", model {r['ve_model']:.3f} (as shipped {r['ve_model_as_shipped']:.3f}) mm³"
        out.append(f"    {r['name']}: Ø{r['diameter']:.2f}, tilt {r['tilt_deg']:.0f}°, layers {h} mm, error {r['error']:.3f} mm³"
                   f"{_own_share(r)}, pin Ø{r['pin_diameter']:.3f}{model}")
    return out


#: the STL's own error is named in a hole's line when it is at least this share of the measured error (a
#: hole open on one side, a pocket across it: the model counts only what printing adds)
OWN_SHARE_SHOWN = 0.25


def _own_share(row: dict) -> str:
    """' (… of it the STL's own shape)' where the faceting floor is a large part of the error, else ''."""
    floor, error = row.get("floor"), row["error"]
    if floor is None or error is None or error <= 0 or floor < OWN_SHARE_SHOWN * error:
        return ""
    return f" ({min(floor, error):.3f} of it the STL's own shape: printing adds {max(error - floor, 0.0):.3f})"
