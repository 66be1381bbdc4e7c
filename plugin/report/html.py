"""The report page: one HTML file with its figures as data: URIs, inline CSS and one small inline script.

The page opens offline: a Content-Security-Policy allows images only from data: URIs, the inline style
and the one script (by its hash), and nothing from the network. The script sets
``data-report-ready="yes"`` on <html> once every image has decoded (complete and naturalWidth > 0),
which the tests read from a headless browser.
"""

from __future__ import annotations

import base64
import hashlib
import html

READY_SCRIPT = """\
(function () {
  function check() {
    var imgs = Array.prototype.slice.call(document.images);
    var ok = imgs.filter(function (i) { return i.complete && i.naturalWidth > 0; }).length;
    var root = document.documentElement;
    root.setAttribute("data-images-loaded", ok + "/" + imgs.length);
    root.setAttribute("data-report-ready", imgs.length > 0 && ok === imgs.length ? "yes" : "no");
  }
  if (document.readyState === "complete") { check(); } else { window.addEventListener("load", check); }
})();
"""

SCRIPT_BODY = "\n" + READY_SCRIPT  # exactly what stands between <script> and </script> (the CSP hashes it)

STYLE = """\
body { font-family: "DejaVu Sans", Helvetica, Arial, sans-serif; margin: 24px auto; max-width: 1240px;
       color: #222; line-height: 1.4; padding: 0 12px; }
h1 { font-size: 1.6em; margin-bottom: 0.2em; }
h2 { font-size: 1.25em; border-bottom: 1px solid #ccc; padding-bottom: 2px; margin-top: 1.6em; }
p.meta { color: #555; margin-top: 0; }
div.scroll { overflow-x: auto; }
table { border-collapse: collapse; margin: 0.6em 0 0.3em 0; font-size: 0.85em; }
th, td { border: 1px solid #ccc; padding: 3px 6px; text-align: right; white-space: nowrap; }
th { background: #f0f0f0; white-space: normal; vertical-align: bottom; }
th.l { min-width: 8em; }
td.l, th.l { text-align: left; }
tr.best td { background: #eef7ee; }
tr.worse td { background: #fbeeee; }
p.note { font-size: 0.85em; color: #555; max-width: 1100px; }
figure { margin: 0.6em 0 1.4em 0; }
figure img { max-width: 100%; height: auto; border: 1px solid #ddd; }
figcaption { font-size: 0.9em; color: #444; margin-top: 4px; }
"""


def _f(value, spec: str = ".3f", dash: str = "–") -> str:
    if value is None:
        return dash
    try:
        if value != value:  # NaN
            return dash
    except TypeError:
        return html.escape(str(value))
    return format(value, spec)


def hms(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def _esc(text) -> str:
    return html.escape(str(text), quote=True)


def data_uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def script_hash(script: str) -> str:
    return "sha256-" + base64.b64encode(hashlib.sha256(script.encode("utf-8")).digest()).decode("ascii")


def summary_table(doc: dict) -> str:
    rows = []
    head = ("run", "θx, θy (°)", "WVE (mm³)", "layers", "layer h (mm)", "build time", "filament (m)", "filament (g)",
            "max cusp holes (mm)", "mean |dev| (mm)", "max |dev| (mm)", "VE twin (mm³)", "ω·VE twin (mm³)", "VE model (mm³)")
    rows.append("<tr>" + "".join(f'<th class="{"l" if i == 0 else ""}">{_esc(h)}</th>' for i, h in enumerate(head)) + "</tr>")
    for c in doc["cases"]:
        fid = c["fidelity"]
        cls = ' class="best"' if c["key"] == "optimal_adaptive" else ""
        cells = [
            f'<td class="l">{_esc(c["label"])}</td>',
            f"<td>{_f(c['theta_x'], '.1f')}, {_f(c['theta_y'], '.1f')}</td>",
            f"<td>{_f(c['wve'], '.4f')}</td>",
            f"<td>{c['layers']}</td>",
            f"<td>{_f(c['layer_height_min'], '.2f')}–{_f(c['layer_height_max'], '.2f')}</td>",
            f"<td>{hms(c['estimated_time_s'])}</td>",
            f"<td>{_f(c['filament_mm'] / 1000.0, '.2f')}</td>",
            f"<td>{_f(c['filament_g'], '.1f')}</td>",
            f"<td>{_f(c['max_cusp_holes'], '.3f')}</td>",
            f"<td>{_f(fid['mean_abs_dev'], '.3f')}</td>",
            f"<td>{_f(fid['max_abs_dev'], '.3f')}</td>",
            f"<td>{_f(fid['ve_twin'], '.3f')}</td>",
            f"<td>{_f(fid['ve_twin_weighted'], '.3f')}</td>",
            f"<td>{_f(fid['ve_model'], '.3f')}</td>",
        ]
        rows.append(f"<tr{cls}>" + "".join(cells) + "</tr>")
    return '<div class="scroll"><table id="summary">\n' + "\n".join(rows) + "\n</table></div>"


def holes_table(doc: dict) -> str:
    cases = doc["cases"]
    top = ['<th class="l" rowspan="2">hole</th>', '<th rowspan="2">Ø (mm)</th>', '<th rowspan="2">depth (mm)</th>',
           '<th rowspan="2">weight ω</th>', '<th rowspan="2">VE orig. (mm³)</th>', '<th rowspan="2">VE opt. (mm³)</th>']
    top += [f'<th colspan="4" style="text-align:center">{_esc(c["label"])}</th>' for c in cases]
    sub = "".join("<th>Ø fit</th><th>Ø pin</th><th>mean |dev|</th><th>VE twin</th>" for _ in cases)
    rows = ["<tr>" + "".join(top) + "</tr>", "<tr>" + sub + "</tr>"]
    for i, h in enumerate(doc["holes"]):
        name = _esc(h["name"]) + (" ★" if h["most_important"] else "")
        cells = [f'<td class="l">{name}</td>', f"<td>{_f(h['diameter'], '.3f')}</td>", f"<td>{_f(h['depth'], '.2f')}</td>",
                 f"<td>{'rest' if h['weight'] is None else _f(h['weight'], '.3f')}</td>",
                 f"<td>{_f(h['ve_original'], '.3f')}</td>", f"<td>{_f(h['ve'], '.3f')}</td>"]
        for c in cases:
            m = c["holes"][i] if i < len(c["holes"]) else {}
            cells += [f"<td>{_f(m.get('d_fit'), '.3f')}</td>", f"<td>{_f(m.get('d_inscribed'), '.3f')}</td>",
                      f"<td>{_f(m.get('dev_mean_abs'), '.3f')}</td>", f"<td>{_f(m.get('vol_error'), '.3f')}</td>"]
        rows.append("<tr>" + "".join(cells) + "</tr>")
    return '<div class="scroll"><table id="holes">\n' + "\n".join(rows) + "\n</table></div>"


def hole_fidelity_table(doc: dict) -> str:
    """Per hole: the hole-adaptive run against uniform layers (same orientation) and the part as shipped."""
    from twin import format_layer_range

    rows = doc.get("hole_fidelity") or []
    head = ["hole", "Ø (mm)", "tilt°", "layers (mm)", "error (mm³)", "pin Ø (mm)", "uniform error", "uniform pin",
            "as shipped error", "as shipped pin", "vs uniform", "vs as shipped", "floor (mm³)"]
    out = ['<tr><th class="l">' + _esc(head[0]) + "</th>" + "".join(f"<th>{_esc(h)}</th>" for h in head[1:]) + "</tr>"]
    for r in rows:
        layers = format_layer_range(r["layer_min"], r["layer_max"])
        worse = ' class="worse"' if (r["vs_as_shipped"] or 0) > 1 or (r["vs_uniform"] or 0) > 1 else ""
        cells = [f'<td class="l">{_esc(r["name"])}</td>', f"<td>{_f(r['diameter'], '.2f')}</td>", f"<td>{_f(r['tilt_deg'], '.0f')}</td>",
                 f"<td>{layers}</td>", f"<td>{_f(r['error'], '.3f')}</td>", f"<td>{_f(r['pin_diameter'], '.3f')}</td>",
                 f"<td>{_f(r['uniform_error'], '.3f')}</td>", f"<td>{_f(r['uniform_pin'], '.3f')}</td>",
                 f"<td>{_f(r['as_shipped_error'], '.3f')}</td>", f"<td>{_f(r['as_shipped_pin'], '.3f')}</td>",
                 f"<td>{_f(r['vs_uniform'], '.2f')}</td>", f"<td>{_f(r['vs_as_shipped'], '.2f')}</td>", f"<td>{_f(r['floor'], '.3f')}</td>"]
        out.append(f"<tr{worse}>" + "".join(cells) + "</tr>")
    return '<div class="scroll"><table id="hole-fidelity">\n' + "\n".join(out) + "\n</table></div>"


def render_html(doc: dict, figures: list[tuple[str, str, str, bytes]]) -> str:
    """The page for the report.json document `doc` and figures [(file name, title, caption, PNG bytes)]."""
    part, o, opts, w = doc["part"], doc["orientation"], doc["options"], doc["weights"]
    csp = (f"default-src 'none'; img-src data:; style-src 'unsafe-inline'; script-src '{script_hash(SCRIPT_BODY)}'; "
           "base-uri 'none'; form-action 'none'")
    lo, hi = part["bbox_min"], part["bbox_max"]
    size = " × ".join(f"{b - a:.2f}" for a, b in zip(lo, hi))
    cr = f", CR {w['consistency_ratio']:.4f}" if w["consistency_ratio"] is not None else ""
    alts = [a for a in o["alternatives"] if (a["theta_x"], a["theta_y"]) != (o["theta_x"], o["theta_y"])]
    alt_text = "; ".join(f"({a['theta_x']:.1f}°, {a['theta_y']:.1f}°) {a['wve']:.4f} mm³" for a in alts) or "none"
    out = [
        "<!DOCTYPE html>",
        '<html lang="en">',
        "<head>",
        '<meta charset="utf-8">',
        f'<meta http-equiv="Content-Security-Policy" content="{_esc(csp)}">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>stl2gcode report — {_esc(part['path'])}</title>",
        f"<style>\n{STYLE}</style>",
        "</head>",
        "<body>",
        f"<h1>Hole-aware slicing report: {_esc(part['path'])}</h1>",
        f'<p class="meta">{part["facets"]} facets, {size} mm; {len(doc["holes"])} holes detected '
        f"(weights: {_esc(w['method'])}{cr}). Objective {_esc(opts['objective'])}, search {_esc(opts['search'])}, "
        f"σ1 = {opts['sigma1']}, d = {opts['layer_thickness']} mm; layers {opts['d_min']}–{opts['d_max']} mm, "
        f"cusp threshold {opts['cusp']} mm, uniform runs at {_f(opts['uniform_layer_height'], '.2f')} mm.</p>",
        f'<p class="meta">Orientation θx = {o["theta_x"]:.2f}°, θy = {o["theta_y"]:.2f}° (build direction '
        f"({', '.join(f'{v:.4f}' for v in o['build_direction'])})"
        f"{'' if o['certified'] else ', not certified'}): WVE {o['wve']:.4f} mm³ against {o['wve_original']:.4f} mm³ "
        f"as in the STL. Alternatives: {_esc(alt_text)}.</p>",
        f'<p class="meta">Why: {_esc(o["reason"])}.</p>',
    ]
    for warning in part["warnings"]:
        out.append(f'<p class="note">Mesh warning: {_esc(warning)}</p>')
    out += [
        "<h2>The three slicing runs</h2>",
        summary_table(doc),
        '<p class="note">WVE: the analysis\' objective (eq. 22) at the run\'s orientation. Build time: the G-code time '
        "estimate (acceleration-aware planner). Hole fidelity from the digital twin (the G-code rebuilt bead by bead and "
        "cut across each hole at several stations): |dev| = |printed − design radius| along rays from the axis, mean "
        "over holes and the largest; VE twin = measured volumetric error summed over holes (material inside the design "
        "cylinder plus void in a 0.5 mm annulus); ω·VE twin weights it by the holes' importance; VE model = the paper's "
        "staircase model at the layers actually printed.</p>",
        "<h2>Holes</h2>",
        holes_table(doc),
        '<p class="note">★: the most important hole (largest weight; on a tie the largest wall), the one cut in the virtual print figure. Ø fit: '
        "least-squares circle through the printed wall; Ø pin: largest pin on the axis that fits. Lengths in mm, "
        "volumes in mm³.</p>",
    ]
    if doc.get("hole_fidelity"):
        out += [
            "<h2>Hole fidelity per hole</h2>",
            hole_fidelity_table(doc),
            '<p class="note">Measured on the digital twin (dense cuts along each hole): error = material inside the design '
            "cylinder plus wall material missing and open to the hole (mm³); pin Ø = the largest pin that passes; layers = the "
            "layer heights printed over the hole. Baselines: the same orientation at uniform layers, and the part as shipped "
            "(STL orientation, uniform layers). vs = the hole-adaptive error over the baseline's: above 1 (marked) the hole "
            "came out worse — where the chosen orientation turns a hole the weights do not favour. Floor: the same error of "
            "the STL's own faceted wall.</p>",
        ]
    for name, title, caption, png in figures:
        stem = name.rsplit(".", 1)[0]
        out += [
            f'<h2 id="{_esc(stem)}">{_esc(title)}</h2>',
            "<figure>",
            f'<img src="{data_uri(png)}" alt="{_esc(title)}" data-file="{_esc(name)}">',
            f"<figcaption>{_esc(caption)} Saved beside this page as {_esc(name)}.</figcaption>",
            "</figure>",
        ]
    out += [
        '<p class="note">Made by stl2gcode report; numbers in report.json beside this page.</p>',
        f"<script>{SCRIPT_BODY}</script>",
        "</body>",
        "</html>",
        "",
    ]
    return "\n".join(out)
