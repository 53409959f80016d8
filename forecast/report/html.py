"""report.html: the report for people, self-contained apart from its two PNG figures."""
from __future__ import annotations

from html import escape

STYLE = """body{font-family:sans-serif;max-width:60em;margin:2em auto;color:#222}
table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;padding:.25em .6em;text-align:left}
th{background:#eee}.none{color:#555}.low{color:#1a7f37}.moderate{color:#9a6700}.high{color:#bc4c00}
.severe{color:#cf222e;font-weight:bold}img{max-width:100%}"""


def _fmt(value, digits: int = 3) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return escape(str(value))


def render_html(report: dict) -> str:
    scene = report["scene"]
    rows = []
    summary = report["summary"]
    stats = report["drift"]
    for label, value in (("start", scene["start"]), ("duration (h)", scene["duration_hours"]),
                         ("particles", summary["active_particles"][0] if summary["active_particles"] else 0),
                         ("net centroid drift (km)", stats["net_drift_km"]),
                         ("drift bearing (deg from north)", stats.get("drift_bearing_deg")),
                         ("mean thickness start / end (m)",
                          f"{_fmt(summary['mean_thickness_m'][0])} / {_fmt(summary['mean_thickness_m'][-1])}"),
                         ("mean concentration start / end",
                          f"{_fmt(summary['mean_concentration'][0])} / {_fmt(summary['mean_concentration'][-1])}"),
                         ("ice area end / start", summary["relative_area"][-1]),
                         ("velocity reversals along the bay axis", stats["along_axis_reversals"])):
        rows.append(f"<tr><th>{escape(label)}</th><td>{_fmt(value)}</td></tr>")
    platform_rows = []
    for p in report["platforms"]:
        load = p["load"]
        params = ", ".join(f"{k} = {_fmt(v, 4)}" for k, v in load["parameters"].items())
        cross = p["load_cross_check"]
        cross_params = ", ".join(f"{k} = {_fmt(v, 4)}" for k, v in cross["parameters"].items())
        design_note = p["design_load_source"]
        if design_note != "given":
            design_note += f", h = {_fmt(p['design_thickness_m'])} m"
        vib = p.get("ice_induced_vibration")
        vib_text = "-" if not vib else ("flagged" if vib["flagged"] else "not flagged")
        platform_rows.append(
            f"<tr><td>{escape(p['name'])}</td><td>{escape(p['structure'])}</td><td>{_fmt(p['first_arrival'])}</td>"
            f"<td>{_fmt(p['hours_with_ice'])}</td>"
            f"<td>{_fmt(p['max_thickness_m'])}</td><td>{_fmt(p['max_concentration'])}</td>"
            f"<td>{_fmt(p['max_drift_speed_m_s'])}</td><td>{_fmt(load['force_mn'])} MN<br><small>{escape(load['method'])}:"
            f" {escape(load['formula'])}; {escape(params)}</small></td>"
            f"<td>{_fmt(cross['force_mn'])} MN<br><small>{escape(cross['formula'])}; {escape(cross_params)}</small></td>"
            f"<td>{_fmt(p['design_load_mn'])} MN<br><small>{escape(design_note)}</small></td>"
            f"<td>{_fmt(p['load_ratio'])}</td>"
            f"<td>{vib_text}</td><td class=\"{p['risk_level']}\">{p['risk_level']}</td></tr>")
    warnings = "".join(f"<li>{escape(w)}</li>" for w in report.get("warnings", [])) or "<li>none</li>"
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>icedrift report {escape(scene['name'])}</title>
<style>{STYLE}</style></head><body>
<h1>Sea-ice drift forecast: {escape(scene['name'])}</h1>
<p>{escape(scene['start'])}, {scene['duration_hours']:g} h, rheology {escape(scene['physics']['rheology'])},
thermodynamics {'on' if scene['physics']['thermodynamics'] else 'off'}.</p>
<h2>Summary</h2><table>{''.join(rows)}</table>
<h2>Map</h2><img src="map.png" alt="drift map">
<h2>Time series</h2><img src="timeseries.png" alt="time series">
<h2>Platforms</h2>
<table><tr><th>platform</th><th>structure</th><th>first ice</th><th>hours with ice</th><th>max h (m)</th>
<th>max A</th><th>max speed (m/s)</th><th>load at max h</th><th>Korzhavin</th><th>design load</th>
<th>load / design</th><th>vibration</th>
<th>risk</th></tr>{''.join(platform_rows) or '<tr><td colspan="13">no platforms</td></tr>'}</table>
<p class="none">Risk levels: none (no ice with A &ge; 0.15 reaches the site), low (load ratio &lt; 0.5),
moderate (0.5-0.8), high (0.8-1.0 or cone vibration flagged), severe (&ge; 1.0); the ratio compares
the load at the largest forecast floe thickness with the platform's design ice.</p>
<h2>Warnings</h2><ul>{warnings}</ul>
</body></html>
"""
