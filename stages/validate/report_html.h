// The validation report as one self-contained HTML file: the report JSON written by the validate
// stage in, a page a person can open from disk (or from a CI artifact, offline) out.
//
// Self-contained means: no network reference of any kind. Styles are one inline <style>, charts are
// inline <svg> (no xmlns attribute, which inline SVG in HTML does not need), images appear only as
// the data: URIs already present in the JSON (anything else is dropped, not linked), and there is
// no JavaScript at all: collapsible parts are <details>, navigation is plain #anchors. Every string
// taken from the JSON (episode ids, instructions, messages, names) is HTML-escaped, and "://" in
// such text is written as "&#58;//" so the page never contains an http(s):// substring.
//
// The output is a pure function of the JSON: same JSON, same bytes (numbers are formatted with
// std::to_chars, which does not depend on the locale; JSON objects iterate in sorted key order).
// Every part except "title" is optional: a missing section renders as "none" or is skipped.
// Degenerate data (empty arrays, all-equal values, NaN/inf or null samples) still gives valid SVG:
// non-finite samples are gaps in a line, never "nan" in a coordinate.
//
// Usage:
//   Json report = ...;                                  // as written by the validate stage
//   std::string html = RenderReportHtml(report);
//   // write html to <workspace>/validate/report.html (temporary name, then rename)
//
// Page order, what is wrong first: the gate banner and summary counts (errors, warnings, infos,
// episodes with errors, quarantined; episodes checked, gate limits); "Findings": one table of the
// checks with findings, worst first (severity error > warning > info, then episodes affected, then
// findings; ties keep the report's check order), each row with its first listed finding; the
// checks without findings (and the disabled ones) in one collapsed <details> line that opens to
// what each looks for; then per check with findings its worst findings; the quarantine list; the
// dataset (counts, cameras, rate, instructions); state and action histograms (q01 / q99 marked);
// stride / keyframe diagnostics (table, mean distance vs k, PCA scatter); last, one
// <section id="ep-<ordinal>"> per episode the report keeps, headed by its id (findings, traces,
// gripper signal with keyframes, thumbnails, point-cloud previews). Episodes are linked
// (#ep-<ordinal>) only where the page has their section.
#pragma once

#include <string>

#include "pipeline/json_util.h"

namespace lastcot {

// Renders the report JSON (schema: see stages/validate, "report JSON") as a complete HTML document.
// Never fails: unexpected types are rendered as their JSON text or skipped.
std::string RenderReportHtml(const Json& report);

}  // namespace lastcot
