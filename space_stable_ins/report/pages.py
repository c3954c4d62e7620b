"""One report page per kind of study JSON (and the output directory of ``ssins run``).

Each builder turns a study's JSON into a :class:`page.Page`: what the page
answers, its inputs (scenario, error model, seeds, runs), the verdict in
words, tables with labelled columns and units (east, not lon; %, not
fractions) and figures with captions.  Kinds without a builder get the
generic page (every scalar, flat mapping and table of the JSON, units taken
from the key's suffix).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from ..studies import terms
from .page import Column, Figure, Page, ReportError, Section, Table, format_value

NMI = "nmile"
# users'-unit suffixes of scenario keys and JSON keys -> (unit shown); longest first
SUFFIX_UNITS = (("_deg_h_sqrt_h", "°/h/√h"), ("_deg_sqrt_h", "°/√h"), ("_ug_sqrt_hz", "µg/√Hz"),
                ("_ug_sqrt_s", "µg/√s"), ("_arcsec_sqrt_hz", "″/√Hz"), ("_deg_s", "°/s"), ("_deg_h", "°/h"),
                ("_arcsec", "″"), ("_ppm", "ppm"), ("_ug", "µg"), ("_nmi", NMI), ("_nmile", NMI), ("_deg", "°"),
                ("_db", "dB"), ("_hz", "Hz"), ("_ms", "ms"), ("_mps", "m/s"), ("_m", "m"), ("_s", "s"),
                ("_h", "h"), ("_pct", "%"), ("_kg_m2", "kg m²"), ("_kg_m", "kg m"), ("_nms", "N m s"),
                ("_nm", "N m"), ("_per_s", "1/s"))
WORDS = {"lat": "latitude", "lon": "east", "std": "1σ", "rms": "RMS", "tau": "τ", "arw": "ARW", "vrw": "VRW",
         "rrw": "rate random walk", "p50": "50 %", "p95": "95 %", "cep": "CEP", "nmi": ""}


def split_unit(key: str) -> tuple[str, str | None]:
    """('label', 'unit') of a JSON or scenario key from its suffix ('max_lat_nmi' -> 'max latitude', 'nmile');
    unit None when the key has no known suffix."""
    for suffix, unit in SUFFIX_UNITS:
        if key.endswith(suffix) and len(key) > len(suffix):
            return _words(key[:-len(suffix)]), unit
    return _words(key), None


def _words(key):
    return " ".join(w for w in (WORDS.get(p, p) for p in key.split("_")) if w)


def generic_column(key: str) -> Column:
    return Column(key, *split_unit(key))


def _cols(*specs):
    return [Column(*s) if isinstance(s, tuple) else s if isinstance(s, Column) else generic_column(s)
            for s in specs]


def _fig(path, caption):
    return Figure(Path(path), caption)


def describe_errors(errors: dict[str, Any] | None) -> str:
    """The scenario's ``errors:`` mapping in words with units ('none' when empty)."""
    if not errors:
        return "none (no instrument errors)"
    parts = []
    for section in ("gyro", "accel"):
        sec = errors.get(section) or {}
        items = []
        for k, v in sec.items():
            if isinstance(v, dict):
                label, unit = split_unit(k)
                items.append(f"{label} " + ", ".join(f"{a} {format_value(b)}" for a, b in v.items()) + f" {unit or ''}")
            else:
                label, unit = split_unit(k)
                items.append(f"{label} {format_value(v)} {unit or ''}".rstrip())
        if items:
            parts.append(f"{section}: " + "; ".join(items))
    for k, v in errors.items():
        if k not in ("gyro", "accel"):
            label, unit = split_unit(k)
            parts.append(f"{label} {format_value(v)} {unit or ''}".rstrip())
    return " | ".join(parts)


def _figures(doc, images, captions, default):
    """Figures of ``images`` with the caption of the first matching file-name ending in ``captions``."""
    out = []
    for p in images:
        text = next((c for end, c in captions if Path(p).name.endswith(end)), default)
        out.append(_fig(p, text))
    return out


def _days(days):
    return f"{days:g} day" + ("" if days == 1 else "s")


def _sym(name):
    t = terms.TERMS.get(name)
    return t.symbol if t else name


def _param(name):
    return {"dB_z": "δB_z", "L_x": "L_x", "L_y": "L_y", "pump_power": "pump power"}.get(name, name)


def _unit(u):
    return {"deg/h": "°/h", "arcsec": "″", "ug": "µg", "deg": "°"}.get(u, u)


# ------------------------------------------------------------------------------------------------ budget

def budget(doc: dict[str, Any], src: str, images: list[Path]) -> Page:
    target, days, lat = doc.get("target_nmi"), doc.get("days"), doc.get("latitude_deg")
    rows = [dict(r, symbol=f"{_sym(r['term'])} [{_unit(r['unit'])}]") for r in doc.get("rows", [])]
    page = Page("budget", f"Requirement allocation: {target:g} nmile in {_days(days)} at {lat:g}° N", src,
                lead=(f"What must each error term meet so that the max radial error stays within {target:g} nmile "
                      f"over {_days(days)}? Limits per term alone, and shared between all terms."))
    page.inputs = [("target", f"{target:g} nmile max radial error"), ("mission", f"{_days(days)} ({doc['hours']:g} h)"),
                   ("latitude", f"{lat:g}°"), ("vehicle", "at rest on the surface, no horizontal damping"),
                   ("limits checked by simulation", "yes, batch engine at " f"{doc.get('nav_rate_hz', 10):g} Hz"
                    if doc.get("checked_by_simulation") else "no (Eq. 12/14 only)"),
                   ("terms", f"{len(rows)}: " + ", ".join(_sym(r['term']) for r in doc.get('rows', []))),
                   ("seeds, runs", "none: deterministic (every term is a constant)")]
    ps = doc.get("paper_set") or {}
    alone_fail = [_sym(r["term"]) for r in doc.get("rows", []) if r.get("paper_holds_alone") is False]
    if ps:
        lo, hi = ps.get("max_radial_nmi_range", [math.nan, math.nan])
        frac = ps.get("fraction_of_signs_meeting_target")
        ok = hi <= target
        page.verdicts.append((ok, (
            f"The paper's requirement set together gives {lo:.3g} … {hi:.3g} nmile over the sign combinations it "
            f"leaves open: {'it meets' if ok else 'it does not meet'} {target:g} nmile"
            # a study JSON without this key: its TypeError is from_json's one line 'not a readable ... study'
            + ("" if ok else f" ({100 * frac:.0f} % of the sign combinations do; every term scaled by "  # type: ignore[operator]
                             f"{ps.get('scale_to_meet_target_every_sign', math.nan):.3g} meets it whatever the "
                             "signs)") + ".")))
    page.verdicts.append((not alone_fail, (
        "Each of the paper's requirements alone meets the target." if not alone_fail else
        "Alone, the paper's requirement for " + ", ".join(alone_fail) + " already misses the target (column "
        "'paper holds alone')." )))
    al = doc.get("allocation") or {}
    wc, rss = al.get("worst_case") or {}, al.get("rss") or {}
    if wc and rss:
        page.verdicts.append((None, (
            f"Worst-case allocation (each term limit / N, signs aligned): at most "
            f"{wc.get('max_radial_nmi_over_signs', math.nan):.3g} nmile whatever the signs, a guarantee. "
            f"Root-sum-square allocation (limit / √N): {rss.get('min_radial_nmi_over_signs', math.nan):.3g} … "
            f"{rss.get('max_radial_nmi_over_signs', math.nan):.3g} nmile, meeting the target for "
            f"{100 * rss.get('fraction_of_signs_meeting_target', math.nan):.0f} % of the sign combinations: "
            "statistical, not a guarantee.")))
    sim = "limit" if doc.get("checked_by_simulation") else "limit_eq14"
    page.sections.append(Section(
        "Limits and allocations per term", table=Table(_cols(
            ("symbol", "term [unit]"), ("paper", "paper's value", "term unit"),
            ("paper_alone_nmi_eq14", "paper's value alone, Eq. 14", NMI),
            ("limit_eq14", "limit alone, Eq. 12/14", "term unit"),
            (sim, "limit alone, simulated" if sim == "limit" else "limit alone (not simulated)", "term unit"),
            ("alloc_worst_case", "worst-case share", "term unit"), ("alloc_rss", "RSS share", "term unit"),
            ("paper_holds_alone", "paper holds alone"), ("paper_holds_worst_case", "paper holds, worst case"),
            ("paper_holds_rss", "paper holds, RSS")), rows,
            caption="Values are in each term's own unit (first column). 'Limit alone': the largest value of the "
                    "term, all others zero, that meets the target. Shares: what each term may have when all "
                    "share the target. 'Holds': the paper's value is within that limit or share.")))
    page.sections.append(Section("Limits against latitude", figures=_figures(doc, images, [(
        "budget_latitude.png", f"Single-term limits (Eq. 12/14) from the equator to 85° for {target:g} nmile in "
        f"{_days(days)}, one panel per unit; dotted lines: the paper's values. A term whose curve lies below its "
        "dotted line cannot meet the target alone at that latitude.")], "Figure of the budget study.")))
    return page


# ------------------------------------------------------------------------------------------------ physics

def physics(doc: dict[str, Any], src: str, images: list[Path]) -> Page:
    p = doc.get("params") or {}
    page = Page("physics", f"Comagnetometer physics requirements: {doc['target_nmi']:g} nmile in {_days(doc['days'])} "
                f"at {doc['latitude_deg']:g}° N", src,
                lead="How stable must the cell's field, light shifts and pump power be for the navigation target "
                     "(Eq. 3/4 carried down from the requirement allocation)?")
    units_ = {"gamma_e": "rad s⁻¹ T⁻¹", "gamma_n": "rad s⁻¹ T⁻¹", "gamma": "rad s⁻¹ T⁻¹", "P_z": "",
              "R_tot": "s⁻¹", "L_pump": "T", "theta_pump": "rad", "Q": ""}
    names = {"gamma_e": "γ_e (electron)", "gamma_n": "γ_n (²¹Ne)", "gamma": "γ (comagnetometer)", "P_z": "P_z^e",
             "R_tot": "R_tot^e", "L_pump": "L_pump (pump light shift)", "theta_pump": "θ_pump (pump tilt)",
             "Q": "Q (slowing-down factor)"}
    page.inputs = [(names.get(k, k), f"{format_value(v)} {units_.get(k, '')}".rstrip()) for k, v in p.items()]
    page.inputs.append(("seeds, runs", "none: deterministic"))
    rows = [dict(r, name=f"{_param(r['parameter'])} [{r['unit']}]", limited=_sym(r.get("limited_by", "")))
            for r in doc.get("rows", [])]
    if rows:
        page.verdicts.append((None, "; ".join(
            f"{_param(r['parameter'])} must stay within {format_value(r['requirement_allocated'])} {r['unit']} "
            f"(allocated; {format_value(r['requirement_alone'])} {r['unit']} alone), bound by {r['limited']}"
            for r in rows) + "."))
    page.sections.append(Section("Requirements", table=Table(_cols(
        ("name", "parameter [unit]"), ("limited", "binding navigation term"),
        ("requirement_alone", "allowed change, alone", "parameter unit"),
        ("requirement_allocated", "allowed change, allocated (RSS)", "parameter unit")), rows)))
    pairs = [dict(r, name=f"{_param(r['parameter'])} [{r['unit']}]", term=_sym(r.get("nav_term", "")))
             for r in (doc.get("tables") or {}).get("all_pairs", [])]
    page.sections.append(Section("Every parameter against every navigation term", table=Table(_cols(
        ("name", "parameter [unit]"), ("gyro", "comagnetometer"), ("term", "navigation term"),
        ("nav_limit_alone", "term limit alone", "term unit"), ("nav_limit_allocated", "term limit allocated",
                                                                "term unit"),
        ("requirement_alone", "allowed change, alone", "parameter unit"),
        ("requirement_allocated", "allowed change, allocated", "parameter unit")), pairs,
        caption="Term limits in the navigation term's unit (°/h or ppm), allowed changes in the parameter's.")))
    page.sections.append(Section("Requirements at a glance", figures=_figures(doc, images, [(
        "physics_requirements.png", "Allowed change of each cell parameter (log scale), alone and with its RSS "
        "share of the budget; the label names the navigation term that binds it.")], "Figure of the physics "
        "study.")))
    return page


# ------------------------------------------------------------------------------------------------ Monte Carlo

def _mc_inputs(doc):
    return [("scenario", str(doc.get("scenario"))), ("error model", describe_errors(doc.get("errors"))),
            ("constant terms drawn", {"normal": "normal, σ = the scenario's value", "sign": "random sign",
                                      "fixed": "fixed (only the random processes vary)"}.get(doc.get("draw"),
                                                                                              str(doc.get("draw")))),
            ("runs", f"{doc.get('runs')} × {doc.get('hours', math.nan):g} h"),
            ("seeds", f"base seed {doc.get('seed')}: run i draws its constants from SeedSequence([{doc.get('seed')}, "
                      "i, 0]) and its noise from SeedSequence([seed, i, 1])"),
            ("navigation rate", f"{doc.get('nav_rate_hz', math.nan):g} Hz"), ("executor", str(doc.get("executor")))]


def montecarlo(doc: dict[str, Any], src: str, images: list[Path]) -> Page:
    n, hours = doc.get("runs"), doc.get("hours", math.nan)
    page = Page("montecarlo", f"Monte Carlo: {doc.get('scenario')}, {n} runs × {hours:g} h", src,
                lead="How large is the position error over many random draws of the error model, and does it match "
                     "the covariance analysis?")
    page.inputs = _mc_inputs(doc)
    f = doc.get("final") or {}
    if f:
        page.verdicts.append((None, (
            f"At {hours:g} h the radial error is {f['radial_p50']:.3g} nmile or less in half of the runs (CEP), "
            f"{f['radial_p95']:.3g} nmile or less in 95 % of them; RMS {f['radial_rms']:.3g} nmile. 1σ latitude "
            f"{f['lat_std']:.3g}, east {f['lon_std']:.3g} nmile; the means ({f['lat_mean']:+.3g} / "
            f"{f['lon_mean']:+.3g} nmile) should be 0 within the sampling error.")))
    cov = doc.get("covariance") or {}
    ag = cov.get("agreement")
    if ag:
        page.verdicts.append((ag["agree"], ag["verdict"] + " Method: " + ag["method"] + "."))
    elif cov:
        page.verdicts.append((None, "No agreement verdict: it needs the normal draw (a zero-mean Gaussian)."))
    page.sections.append(Section(
        "Statistics over the runs", table=Table(_cols(
            ("time_h", "time", "h"), ("lat_mean", "mean latitude error", NMI), ("lon_mean", "mean east error", NMI),
            ("lat_std", "1σ latitude", NMI), ("lon_std", "1σ east", NMI), ("radial_rms", "radial RMS", NMI),
            ("radial_p50", "radial 50 % (CEP)", NMI), ("radial_p95", "radial 95 %", NMI)), doc.get("rows", []),
            caption="Every 24 h and at the end. 1σ: sample standard deviation over the runs; radial 50 % / 95 %: "
                    "the radius that holds half / 95 % of the runs.")))
    if ag:
        page.sections.append(Section("Monte Carlo against the covariance", table=Table(_cols(
            ("time_h", "epoch", "h"), ("spread_ratio", "spread MC / covariance"),
            ("lat_sigma_ratio", "RMS latitude MC / covariance 1σ"), ("east_sigma_ratio", "RMS east MC / covariance 1σ"),
            ("statistic", "χ² statistic"), ("dof", "degrees of freedom"), ("p_value", "p-value (two-sided)"),
            ("rejected", "rejected")), ag["rows"],
            # a study JSON without this key: its TypeError is from_json's one line 'not a readable ... study'
            caption=f"Under agreement the spread ratio is 1 within about ±{2 * math.sqrt(2 / max(2 * n, 1)):.2f} "  # type: ignore[operator]
                    f"(2σ for {n} runs); an epoch is rejected when its p-value is below "
                    f"{100 * ag['level_per_epoch']:.3g} %.")))
    page.sections.append(Section("Error over time", figures=_figures(doc, images, [(
        "_montecarlo.png", f"Top: radial error over the {n} runs — median, 25–75 % and 5–95 % bands, RMS, and (dotted) "
        "the covariance analysis' radial RMS. Bottom: Monte Carlo 1σ and mean of the latitude and east errors, "
        "and the covariance 1σ (dotted).")], "Figure of the Monte Carlo.")))
    return page


# ------------------------------------------------------------------------------------------------ covariance

def covariance(doc: dict[str, Any], src: str, images: list[Path]) -> Page:
    hours = doc.get("hours", math.nan)
    page = Page("covariance", f"Covariance analysis: {doc.get('scenario')}, {hours:g} h", src,
                lead="The 1σ position error of the linear error model (Eq. 9) for the scenario's random error "
                     "model, without simulation: the fast answer for a vehicle at rest.")
    page.inputs = [("scenario", str(doc.get("scenario"))), ("error model", describe_errors(doc.get("errors"))),
                   ("constant terms", f"{doc.get('draw')} draw: variance = value²" if doc.get("draw") != "fixed"
                    else "fixed: no covariance"), ("duration", f"{hours:g} h"),
                   ("seeds, runs", "none: the covariance is propagated, not sampled"),
                   ("computed in", f"{doc.get('seconds', math.nan):.2f} s")]
    rows = doc.get("rows", [])
    if rows:
        e = rows[-1]
        page.verdicts.append((None, (
            f"At {e['time_h']:g} h: 1σ latitude {e['lat_sigma_nmi']:.3g} nmile, east {e['lon_sigma_nmi']:.3g} nmile, "
            f"radial RMS {e['radial_rms_nmi']:.3g} nmile; a radial error of 2.45 × the radial RMS/√2 holds 95 % of "
            "the runs when latitude and east are equal and independent.")))
    page.sections.append(Section("1σ envelopes", table=Table(_cols(
        ("time_h", "time", "h"), ("lat_sigma_nmi", "1σ latitude", NMI), ("lon_sigma_nmi", "1σ east", NMI),
        ("radial_rms_nmi", "radial RMS", NMI)), rows, caption="Every 24 h and at the end.")))
    page.sections.append(Section("Envelopes over time", figures=_figures(doc, images, [(
        "_covariance.png", "1σ latitude and east error and the radial RMS of the linear model over the run.")],
        "Figure of the covariance analysis.")))
    return page


# ------------------------------------------------------------------------------------------------ attribution

def attribution(doc: dict[str, Any], src: str, images: list[Path]) -> Page:
    rows = [dict(r, name=_sym(r["source"])) for r in doc.get("rows", [])]
    page = Page("attribution", f"Error attribution: {doc.get('scenario')}, {doc.get('hours', math.nan):g} h", src,
                lead="Which error source eats the budget? Each source's part of the position error and its share "
                     "of the mean-square radial error.")
    method = {"sim": "simulation: every non-zero source alone through the batch engine, same seed",
              # no 'method' in the JSON: get(None) gives the default, 'None'
              "eq14": "Eq. (12)/(14) for the constant terms"}.get(doc.get("method"), str(doc.get("method")))  # type: ignore[arg-type]
    page.inputs = [("scenario", str(doc.get("scenario"))), ("full run", str(doc.get("full_from"))),
                   ("method", method), ("duration", f"{doc.get('hours', math.nan):g} h"),
                   ("error model", describe_errors(doc.get("errors")) if "errors" in doc else
                    "the sources in the table (values: see the scenario)"),
                   ("seed", str(doc.get("seed", "the scenario's")) + " (one realisation; runs: 1)")]
    srcs = sorted((r for r in rows if r["source"] != "residual"), key=lambda r: -r["share_of_ms_radial"])
    top, acc = [], 0.0
    for r in srcs:
        top.append(r)
        acc += r["share_of_ms_radial"]
        if acc >= 0.5:
            break
    if top:
        page.verdicts.append((None, (
            ", ".join(f"{r['name']} ({100 * r['share_of_ms_radial']:.1f} %)" for r in top)
            + f" make up {100 * acc:.0f} % of the mean-square radial error; the full run's max radial error is "
              f"{doc.get('max_radial_full_nmi', math.nan):.3g} nmile.")))
    res = doc.get("residual_max_radial_nmi")
    if res is not None:
        rel = doc.get("residual_relative", math.nan)
        page.verdicts.append((rel < 0.01, (
            f"The parts add up to the full run within {res:.2g} nmile ({100 * rel:.2g} % of its max radial error): "
            + ("the split is complete." if rel < 0.01 else "something is missing (a coupling between sources?).")
            + f" Shares sum to {100 * doc.get('sum_of_shares', math.nan):.2f} %.")))
    page.sections.append(Section("Contributions", table=Table(_cols(
        ("name", "error source"), ("share_of_ms_radial", "share of the mean-square radial error", "%", 100.0, ",.2f"),
        ("max_lat_nmi", "max |latitude error|", NMI), ("max_lon_nmi", "max |east error|", NMI),
        ("max_radial_nmi", "max radial error", NMI), ("final_lat_nmi", "final latitude error", NMI),
        ("final_lon_nmi", "final east error", NMI)), rows,
        caption="share_i = Σ_t c_i·e / Σ_t |e|² (c_i: the source's error vector, e: the full run's); the residual "
                "is full run − Σ parts.")))
    page.sections.append(Section("Contributions over time", figures=_figures(doc, images, [
        ("_attribution.png", "Signed contributions of each source to the latitude (top) and east (bottom) error, "
                             "stacked (positive up, negative down), with the full run (black) and the residual "
                             "(red dotted)."),
        ("_attribution_shares.png", "Each source's share of the mean-square radial error.")],
        "Figure of the attribution.")))
    return page


# ------------------------------------------------------------------------------------------------ compare

RUN_COLUMNS = (("run", "run"), ("engine", "engine"), ("scenario", "scenario"), ("duration_h", "duration", "h"),
               ("max_lat_nmi", "max |latitude error|", NMI), ("max_east_nmi", "max |east error|", NMI),
               ("max_radial_nmi", "max radial error", NMI), ("rms_radial_nmi", "radial RMS", NMI),
               ("final_radial_nmi", "final radial error", NMI), ("hours_per_nmile", "hours per nmile", "h/nmile"),
               Column("notes", "notes", text=True))


def compare(doc: dict[str, Any], src: str, images: list[Path]) -> Page:
    rows = doc.get("rows", [])
    page = Page("compare", "Comparison: " + " vs ".join(str(r.get("run")) for r in rows), src,
                lead="The same question answered by several runs (graph or batch): their errors side by side and "
                     "how far each is from the first.")
    page.inputs = [(f"run {r.get('run')}", f"{r.get('path')} ({r.get('engine')}, scenario {r.get('scenario')}, "
                    f"{format_value(r.get('duration_h'))} h every {format_value(r.get('interval_s'))} s)")
                   for r in rows]
    diff = doc.get("scenario_diff")
    page.inputs.append(("scenarios differ in", "nothing" if not diff else "; ".join(
        f"{d['key']}: " + ", ".join(f"{k} = {v}" for k, v in (d.get("values") or {}).items()) for d in diff)))
    md = doc.get("max_difference") or {}
    if md.get("pairs"):
        big = max(md["pairs"], key=lambda p: p.get("max_radial_nmi") or 0.0)
        page.verdicts.append((None, (
            f"Largest difference from {md.get('reference')}: {format_value(big.get('max_radial_nmi'))} nmile radial "
            f"({big.get('run')}, over {format_value(big.get('common_span_h'))} h in common).")))
    page.sections.append(Section("Errors of each run", table=Table(_cols(*RUN_COLUMNS), rows,
                                                                   caption="'Hours per nmile': the mission time "
                                                                           "until the radial error first reaches "
                                                                           "1 nmile (– : never).")))
    if md.get("pairs"):
        page.sections.append(Section(f"Difference from {md.get('reference')}", table=Table(_cols(
            ("run", "run"), ("common_span_h", "common span", "h"), ("interval_s", "compared every", "s"),
            ("max_lat_nmi", "max |latitude difference|", NMI), ("max_lon_nmi", "max |east difference|", NMI),
            ("max_radial_nmi", "max radial difference", NMI), ("t_max_h", "at", "h"),
            ("interpolated", "interpolated")), md["pairs"])))
    page.sections.append(Section("Plots", figures=_figures(doc, images, [
        ("_errors.png", "Latitude and east error of every run over time."),
        ("_differences.png", "Difference of each run from the first over their common time span.")],
        "Figure of the comparison.")))
    return page


def run_dir(rows: list[dict[str, Any]], src: str, images: list[Path]) -> Page:
    page = Page("run", f"Batch run: {Path(src).name}", src,
                lead="The position error of each `ssins run` in this directory.")
    page.inputs = [("directory", src), ("runs", ", ".join(r["run"] for r in rows)),
                   ("scenario, error model, seed", "those of the scenario each CSV is named after (ssins run)")]
    for r in rows:
        hpn = r["hours_per_nmile"]
        page.verdicts.append((None, (
            f"{r['run']}: max radial error {r['max_radial_nmi']:.3g} nmile over {r['duration_h']:g} h; "
            + (f"1 nmile is first reached after {hpn:.3g} h." if math.isfinite(hpn) else
               "1 nmile is not reached."))))
    page.sections.append(Section("Error summary", table=Table(_cols(
        ("run", "run"), ("duration_h", "duration", "h"), ("max_lat_nmi", "max |latitude error|", NMI),
        ("max_east_nmi", "max |east error|", NMI), ("max_radial_nmi", "max radial error", NMI),
        ("final_radial_nmi", "final radial error", NMI), ("hours_per_nmile", "hours per nmile", "h/nmile")), rows)))
    page.sections.append(Section("Plots", figures=[_fig(p, f"{Path(p).stem.replace('_', ' ')}: latitude and east "
                                                           "error over time (dashed: Eq. 12/14).")
                                                   for p in images]))
    return page


# ------------------------------------------------------------------------------------------------ bandwidth

def _row(rows, mode, bw):
    return next((r for r in rows if r.get("mode") == mode and r.get("bandwidth_hz") == bw
                 and r.get("status") == "ok"), None)


def _design_text(doc):
    t = doc.get("design")
    if not t:
        return f"highest loop frequency with {doc.get('design_targets')}"
    return (f"highest loop frequency with phase margin ≥ {t['phase_margin_deg']:g}°, gain margin ≥ "
            f"+{t['gain_margin_db']:g} dB up and ≤ −{t['lower_gain_margin_db']:g} dB down")


def _g(v, fmt=".3g"):
    return format_value(v, fmt=fmt)


def _nav_text(r, lead):
    parts = [f"{_g(r[k])} nmile {when}" for k, when in (("max_radial_nmi_24h", "in 24 h"),
                                                          ("max_radial_nmi_168h", "in 7 days"))
             if r.get(k) is not None]
    return lead + " and ".join(parts) if parts else ""


def short_status(status: str) -> str:
    """'ok', 'no design', or 'diverged at 0.321 s: <what>' (the bandwidth study's status in a table cell)."""
    if status.startswith("diverged:") and " at t = " in status:
        when = status.split(" at t = ", 1)[1].split(":", 1)
        what = when[1].split("(", 1)[0].strip() if len(when) > 1 else ""
        return f"diverged at {when[0].strip()}" + (f": {what}" if what else "")
    return "no design" if status.startswith("no design") else status


def bandwidth(doc: dict[str, Any], src: str, images: list[Path]) -> Page:
    c = doc.get("conditions") or {}
    ss = c.get("sea_state") or {}
    d = doc.get("computation_delay_samples", c.get("computation_delay_samples"))
    rate = c.get("servo_rate_hz", math.nan)
    rows = doc.get("rows", [])
    page = Page("bandwidth", f"Comagnetometer bandwidth and the platform servo (Sect. 3.2): {doc.get('scenario')}", src,
                lead="Does the prototype's 10-Hz comagnetometer carry the platform servo, and what does more than "
                     "100 Hz buy? For each bandwidth and measurement mode the servo is designed for that sensor "
                     "with the delays of a digital servo, then run under the sea state.")
    comag = (c.get("platform") or {}).get("comagnetometer") or {}
    page.inputs = [
        ("scenario", str(doc.get("scenario"))),
        ("sea state", f"roll {ss.get('roll_deg', math.nan):.3g}° / {ss.get('roll_period_s', math.nan):g} s, pitch "
                      f"{ss.get('pitch_deg', math.nan):.3g}° / {ss.get('pitch_period_s', math.nan):g} s, yaw "
                      f"{ss.get('yaw_deg', math.nan):.3g}° / {ss.get('yaw_period_s', math.nan):g} s; "
                      f"{c.get('speed_mps', 0):g} m/s at {c.get('latitude_deg', math.nan):g}° N"),
        # a study JSON without this key: its TypeError is from_json's one line 'not a readable ... study'
        ("servo", f"{rate:g} Hz; zero-order hold on the torque + {d} sample(s) ({1e3 * d / rate:.3g} ms) of "  # type: ignore[operator]
                  "computation delay"),
        ("loop design", _design_text(doc)),
        ("comagnetometer read-out noise", f"rate mode {format_value(comag.get('rate_noise_deg_sqrt_h'))} °/√h, angle "
                                          f"mode {format_value(comag.get('angle_noise_arcsec_sqrt_hz'))} ″/√Hz"),
        ("error model", describe_errors(c.get("errors")) + ": the table is the platform's own contribution"),
        ("method", (f"window: servo on for {c.get('window_s', math.nan):g} s, then {c.get('hours', math.nan):g} h "
                    "of navigation with the measured drift and random walk") if doc.get("method") == "window"
         else f"full: servo on for the whole {c.get('hours', math.nan):g} h"),
        ("seed, runs", f"seed {c.get('seed')}, one realisation per row"),
        ("wall time", f"{format_value(doc.get('seconds'), fmt=',.0f')} s")]
    r10, r100 = _row(rows, "rate", 10.0), _row(rows, "rate", 100.0)
    if r10:
        page.verdicts.append((None, (
            f"10 Hz can stabilise the platform in this sea: the rate-mode loop designed for it is "
            f"{_g(r10['loop_hz'])} Hz with {_g(r10['phase_margin_deg'], '.0f')}° phase margin, "
            f"+{_g(r10['gain_margin_db'], '.1f')} / {_g(r10['lower_gain_margin_db'], '.1f')} dB gain margins and "
            f"{_g(r10['delay_margin_ms'])} ms delay margin — but only loosely: the stable element wanders "
            f"{_g(r10['isolation_rms_arcsec'], ',.0f')}″ rms" + _nav_text(r10, ", and the platform alone costs ")
            + ".")))
    if r10 and r100:
        def ratio(k):
            return r10[k] / r100[k] if r10.get(k) and r100.get(k) else None

        page.verdicts.append((None, (
            f"100 Hz allows a {_g(r100['loop_hz'])}-Hz loop ({_g(r100['loop_hz'] / r10['loop_hz'], '.1f')}× "
            f"faster): isolation {_g(r100['isolation_rms_arcsec'])}″ rms ({_g(ratio('isolation_rms_arcsec'), '.0f')}× "
            f"better), platform drift {_g(r100['drift_deg_h'], '.2g')} °/h" + _nav_text(r100, ", ")
            + f"; in rate mode the read-out noise's random walk ({_g(r100['random_walk_deg_sqrt_h'], '.2g')} °/√h) "
              "is integrated into the attitude whatever the bandwidth.")))
    ref = doc.get("reference_loop") or {}
    ref10 = next((r for r in ref.get("rows", []) if r.get("bandwidth_hz") == 10.0), None)
    if ref10 is not None:
        first = next((r["bandwidth_hz"] for r in ref["rows"] if r.get("stable")), None)
        page.verdicts.append((None, (
            f"The {format_value(ref.get('loop_hz'), fmt='.3g')}-Hz loop that the {ref.get('designed_for_hz'):g}-Hz "
            f"sensor allows is {'unstable' if not ref10['stable'] else 'stable'} with the 10-Hz sensor (phase margin "
            f"{ref10['phase_margin_deg']:.0f}°)" + (f"; it is stable from {first:g} Hz on." if first else ".")
            + " The prototype cannot carry the loop a > 100-Hz sensor allows.")))
    for r in rows:
        r["short_status"] = short_status(str(r.get("status", "")))
        if r.get("status") == "ok" and r.get("lower_gain_margin_db") is None:
            r["lower_gain_margin_db"] = -math.inf                # no crossing with |L| > 1: no lower limit
    odd = next((r["status"] for r in rows if r["short_status"] != r["status"]), None)
    margin_cols = _cols(("mode", "mode"), ("bandwidth_hz", "bandwidth", "Hz"), ("loop_hz", "loop", "Hz"),
                        ("crossover_hz", "gain crossover", "Hz"), ("phase_margin_deg", "phase margin", "°", 1, ",.1f"),
                        ("gain_margin_db", "gain margin up", "dB", 1, ",.1f"),
                        ("lower_gain_margin_db", "gain margin down", "dB", 1, ",.1f"),
                        ("delay_margin_ms", "delay margin", "ms", 1, ",.3g"))
    margin_cols.append(Column("short_status", "status", text=True))
    page.sections.append(Section("Margins of each row's loop", table=Table(margin_cols, rows, caption=(
        f"The loop is analysed as a digital servo runs it: plant and Eq. (2) sensor sampled exactly (zero-order "
        f"hold) with {d} sample(s) of computation delay. Gain margin up / down: how far the loop gain may rise / "
        "fall before the loop goes unstable (in rate mode three integrators make it conditionally stable: too "
        "little gain fails too). Delay margin: the extra delay that uses up the phase margin. 'Diverged': the "
        "loop is stable but the sea state drives the platform off its range."
        + (f" The first such message in full: {odd}" if odd else "")))))
    perf_cols = _cols(("mode", "mode"), ("bandwidth_hz", "bandwidth", "Hz"),
                      ("isolation_rms_arcsec", "isolation rms", "″"), ("isolation_max_arcsec", "isolation max", "″"),
                      ("drift_deg_h", "platform drift", "°/h"), ("random_walk_deg_sqrt_h", "random walk", "°/√h"),
                      ("max_radial_nmi_24h", "max radial error, 24 h", NMI),
                      ("max_radial_nmi_168h", "max radial error, 7 days", NMI))
    page.sections.append(Section("Isolation, drift and navigation", table=Table(perf_cols, rows, caption=(
        "Isolation: the stable element's residual rotation after settling. Drift and random walk: of the attitude "
        "knowledge error (navigation computer against the true stable element). Navigation: the platform's own "
        "contribution (no instrument errors)."))))
    ref_rows = [dict(r, gain_margin_db=r["gain_margin_db"] if r.get("stable") else None,
                     lower_gain_margin_db=(r["lower_gain_margin_db"] if r["lower_gain_margin_db"] is not None
                                           else -math.inf) if r.get("stable") else None,
                     delay_margin_ms=r["delay_margin_ms"] if r.get("stable") else None) for r in ref.get("rows", [])]
    page.sections.append(Section(
        f"The loop designed for the {format_value(ref.get('designed_for_hz'))}-Hz sensor with every bandwidth",
        table=Table(_cols(("bandwidth_hz", "bandwidth", "Hz"), ("phase_margin_deg", "phase margin", "°", 1, ",.1f"),
                          ("gain_margin_db", "gain margin up", "dB", 1, ",.1f"),
                          ("lower_gain_margin_db", "gain margin down", "dB", 1, ",.1f"),
                          ("delay_margin_ms", "delay margin", "ms", 1, ",.3g"), ("stable", "closed loop stable")),
                    ref_rows, caption="Gain and delay margins are shown for stable loops only.")))
    s = doc.get("saturation") or {}
    if s:
        page.sections.append(Section("Saturation", text=[
            f"The sea state at a caged comagnetometer (peak hull rate {s['peak_hull_rate_deg_s']:.2f} °/s, "
            f"{s['seconds']:g} s): in rate mode {100 * s['caged_rate_saturated_fraction']:.1f} % of the samples clip "
            f"and the integrated attitude is off by {s['caged_rate_attitude_error_deg']:.3f}° (and growing); in angle "
            f"mode {100 * s['caged_angle_saturated_fraction']:.1f} % clip, the error stays bounded (max "
            f"{s['caged_angle_max_error_deg']:.2f}°).",
            f"Closed loop, {s['severe_sea']} at the 10-Hz rate-mode design: {s['severe_sea_result']}."]))
    page.sections.append(Section("Plots", figures=_figures(doc, images, [
        ("bode.png", f"Open-loop frequency response L of one stable-element axis for each row's loop (exact "
                     f"zero-order hold, {d} sample(s) of computation delay), rate mode left, angle mode right. The "
                     "gain crossover is where |L| = 1; the phase margin is how far the phase is above −180° there. "
                     "Dashed: the 10-Hz sensor with the loop designed for 100 Hz."),
        ("isolation.png", "Isolation (stable-element residual after settling, rms and max) against the "
                          "comagnetometer bandwidth; dotted verticals: rows that diverged or had no design."),
        ("error_growth.png", "Top: the part of the attitude knowledge error driven by the read-out noise (dotted: "
                             "D √t). Bottom: radial navigation error from the platform's drift and random walk.")],
        "Figure of the bandwidth study.")))
    return page


BUILDERS = {"budget": budget, "physics": physics, "montecarlo": montecarlo, "covariance": covariance,
            "attribution": attribution, "compare": compare, "bandwidth": bandwidth}


# ------------------------------------------------------------------------------------------------ generic

def generic(doc: dict[str, Any], src: str, images: list[Path]) -> Page:
    """Any JSON with a 'kind': its scalars, flat sub-mappings and tables; units from the key suffixes."""
    kind = str(doc["kind"])
    page = Page(kind, f"{kind}: {doc.get('scenario', Path(src).stem)}", src)
    page.inputs = [(split_unit(k)[0] + (f" [{split_unit(k)[1]}]" if split_unit(k)[1] else ""), format_value(v))
                   for k, v in doc.items() if _shown(v) and k not in ("kind", "plots")]
    for name, rows in _tables(doc):
        cols = []
        for r in rows:
            cols += [k for k in r if k not in cols]
        page.sections.append(Section(name, table=Table(
            [Column(k, k, "") if k in ("key", "value") else generic_column(k) for k in cols], rows)))
    page.sections.append(Section("Plots", figures=[_fig(p, Path(p).stem.replace("_", " ")) for p in images]))
    return page


def _scalar(v):
    return isinstance(v, (str, int, float, bool)) or v is None


def _shown(v):
    return _scalar(v) or (isinstance(v, list) and len(v) <= 10 and all(_scalar(x) for x in v))


def _tables(doc):
    out = []
    if "rows" in doc:
        out.append(("main table", check_rows(doc["rows"], "'rows'")))
    extra = doc.get("tables") or {}
    if not isinstance(extra, dict):
        raise ReportError("'tables' must map names to tables")
    for name, rows in extra.items():
        out.append((str(name), check_rows(rows, f"tables[{name!r}]")))
    for key, val in doc.items():
        if key in ("rows", "tables", "plots") or not isinstance(val, dict):
            continue
        shown = [{"key": k, "value": v} for k, v in val.items() if _shown(v)]
        if shown:
            out.append((key, shown))
    return out


def check_rows(rows: object, where: str) -> list[dict[str, Any]]:
    if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
        raise ReportError(f"{where}: expected a list of flat mappings (a table)")
    for r in rows:
        for k, v in r.items():
            if not _scalar(v):
                raise ReportError(f"{where}: column {k!r} holds a {type(v).__name__}, not a number or text")
    return rows
