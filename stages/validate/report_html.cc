#include "stages/validate/report_html.h"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstdint>
#include <limits>
#include <map>
#include <optional>
#include <set>
#include <string>
#include <string_view>
#include <tuple>
#include <vector>

namespace lastcot {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

// Fixed chart sizes, so the page layout does not depend on the data.
constexpr double kChartW = 320, kChartH = 120;
constexpr double kMarginL = 50, kMarginR = 8, kMarginT = 10, kMarginB = 16;
constexpr double kCloudSize = 200;

// A fixed palette (Tableau 10): series i gets kPalette[i % 10].
constexpr const char* kPalette[] = {"#4e79a7", "#f28e2b", "#e15759", "#76b7b2", "#59a14f",
                                    "#edc948", "#b07aa1", "#ff9da7", "#9c755f", "#bab0ac"};
const char* Colour(size_t i) { return kPalette[i % (sizeof(kPalette) / sizeof(kPalette[0]))]; }

// ---- JSON access that tolerates anything -------------------------------------------------------

const Json& Field(const Json& j, const char* key) {
  static const Json kNull;
  if (!j.is_object()) return kNull;
  auto it = j.find(key);
  return it == j.end() ? kNull : *it;
}

// The array at j[key], or an empty array when absent or not an array.
const Json& Items(const Json& j, const char* key) {
  static const Json kEmpty = Json::array();
  const Json& v = Field(j, key);
  return v.is_array() ? v : kEmpty;
}

double AsDouble(const Json& v) {
  if (v.is_number()) return v.get<double>();
  if (v.is_boolean()) return v.get<bool>() ? 1.0 : 0.0;
  return kNaN;  // null (how nlohmann writes NaN), strings, objects: a gap
}

std::vector<double> AsDoubles(const Json& v) {
  std::vector<double> out;
  if (!v.is_array()) return out;
  out.reserve(v.size());
  for (const Json& e : v) out.push_back(AsDouble(e));
  return out;
}

std::optional<int64_t> AsInt(const Json& v) {
  if (v.is_number_integer()) return v.get<int64_t>();
  if (v.is_number_float()) {
    const double d = v.get<double>();
    if (std::isfinite(d) && d == std::floor(d) && std::fabs(d) < 9e15)
      return static_cast<int64_t>(d);
  }
  return std::nullopt;
}

// ---- formatting ---------------------------------------------------------------------------------

// %.6g-like (or `digits` significant digits), locale-independent.
std::string Num(double v, int digits = 6) {
  if (std::isnan(v)) return "NaN";
  if (std::isinf(v)) return v > 0 ? "inf" : "-inf";
  if (v == 0) v = 0;  // no "-0"
  char buf[64];
  auto r = std::to_chars(buf, buf + sizeof(buf), v, std::chars_format::general, digits);
  return std::string(buf, r.ptr);
}

// Axis labels: 4 significant digits, so that "-0.01998" fits the left margin (six digits were cut
// off at the left edge, sign first).
std::string AxisNum(double v) { return Num(v, 4); }

// An SVG coordinate: always finite (callers only pass finite values), 0.01 px resolution.
std::string Px(double v) {
  if (!std::isfinite(v)) v = 0;  // defensive: never "nan" in a coordinate
  v = std::round(v * 100) / 100;
  if (v == 0) v = 0;
  char buf[64];
  auto r = std::to_chars(buf, buf + sizeof(buf), v, std::chars_format::fixed, 2);
  std::string s(buf, r.ptr);
  while (!s.empty() && s.back() == '0') s.pop_back();
  if (!s.empty() && s.back() == '.') s.pop_back();
  return s;
}

// HTML-escapes text for element content and double-quoted attributes. "://" becomes "&#58;//" so
// that no URL-looking text from the data reads as a network reference.
std::string Esc(std::string_view s) {
  std::string out;
  out.reserve(s.size() + 8);
  for (size_t i = 0; i < s.size(); ++i) {
    const char c = s[i];
    switch (c) {
      case '&':
        out += "&amp;";
        break;
      case '<':
        out += "&lt;";
        break;
      case '>':
        out += "&gt;";
        break;
      case '"':
        out += "&quot;";
        break;
      case '\'':
        out += "&#39;";
        break;
      case ':':
        if (s.substr(i + 1, 2) == "//") {
          out += "&#58;";
        } else {
          out += c;
        }
        break;
      default:
        out += c;
    }
  }
  return out;
}

// Any JSON value as (unescaped) display text.
std::string Text(const Json& v) {
  if (v.is_null()) return "none";
  if (v.is_string()) return v.get<std::string>();
  if (v.is_boolean()) return v.get<bool>() ? "true" : "false";
  if (auto i = AsInt(v); i && v.is_number_integer()) return std::to_string(*i);
  if (v.is_number()) return Num(v.get<double>());
  return v.dump(-1, ' ', false, Json::error_handler_t::replace);
}

std::string EscText(const Json& v) { return Esc(Text(v)); }

// Only known severities get a colour class; anything else is "other".
std::string SeverityClass(const Json& sev) {
  const std::string s = sev.is_string() ? sev.get<std::string>() : "";
  if (s == "error" || s == "warning" || s == "info") return "sev-" + s;
  return "sev-other";
}

std::string Badge(const Json& sev) {
  return "<span class=\"sev " + SeverityClass(sev) + "\">" + EscText(sev) + "</span>";
}

// ---- SVG helpers --------------------------------------------------------------------------------

// Maps [lo, hi] to [p0, p1]. A degenerate or non-finite range maps everything to the middle; the
// arithmetic is done on halves so that ranges near DBL_MAX do not overflow.
class Scale {
 public:
  Scale(double lo, double hi, double p0, double p1) : lo_(lo), hi_(hi), p0_(p0), p1_(p1) {}
  // nullopt for a non-finite input.
  std::optional<double> operator()(double v) const {
    if (!std::isfinite(v)) return std::nullopt;
    const double span = hi_ / 2 - lo_ / 2;
    double t = 0.5;
    if (std::isfinite(span) && span > 0) t = (v / 2 - lo_ / 2) / span;
    if (!std::isfinite(t)) return std::nullopt;
    t = std::clamp(t, -0.05, 1.05);  // markers outside the range stay near the frame
    return p0_ + t * (p1_ - p0_);
  }

 private:
  double lo_, hi_, p0_, p1_;
};

struct Range {
  double lo = std::numeric_limits<double>::infinity();
  double hi = -std::numeric_limits<double>::infinity();
  void Add(double v) {
    if (!std::isfinite(v)) return;
    lo = std::min(lo, v);
    hi = std::max(hi, v);
  }
  bool empty() const { return lo > hi; }
  // A usable range: [0, 1] when empty, widened around a single value.
  Range Padded() const {
    if (empty()) return {0, 1};
    if (lo == hi) {
      const double pad = std::max(0.5, std::fabs(lo) * 0.05);
      Range r{lo - pad, hi + pad};
      if (std::isfinite(r.lo) && std::isfinite(r.hi)) return r;
      return *this;  // Scale maps a zero span to the middle
    }
    return *this;
  }
};

std::string SvgOpen(double w, double h, const std::string& title) {
  return "<svg class=\"chart\" width=\"" + Px(w) + "\" height=\"" + Px(h) + "\" viewBox=\"0 0 " +
         Px(w) + " " + Px(h) + "\" role=\"img\"><title>" + Esc(title) + "</title>";
}

std::string SvgText(double x, double y, const std::string& text, const char* anchor = "start",
                    const char* fill = "#555") {
  return "<text x=\"" + Px(x) + "\" y=\"" + Px(y) + "\" text-anchor=\"" + anchor + "\" fill=\"" +
         fill + "\">" + Esc(text) + "</text>";
}

std::string SvgLine(double x1, double y1, double x2, double y2, const char* stroke,
                    const char* extra = "") {
  return "<line x1=\"" + Px(x1) + "\" y1=\"" + Px(y1) + "\" x2=\"" + Px(x2) + "\" y2=\"" + Px(y2) +
         "\" stroke=\"" + stroke + "\"" + extra + "/>";
}

// The plot frame with min / max labels on both axes.
std::string Frame(const Range& x, const Range& y, bool x_labels = true) {
  const double l = kMarginL, r = kChartW - kMarginR, t = kMarginT, b = kChartH - kMarginB;
  std::string s = "<rect x=\"" + Px(l) + "\" y=\"" + Px(t) + "\" width=\"" + Px(r - l) +
                  "\" height=\"" + Px(b - t) + "\" fill=\"#fafafa\" stroke=\"#bbb\"/>";
  s += SvgText(l - 3, t + 7, AxisNum(y.hi), "end");
  s += SvgText(l - 3, b, AxisNum(y.lo), "end");
  if (x_labels) {
    s += SvgText(l, b + 12, AxisNum(x.lo), "start");
    s += SvgText(r, b + 12, AxisNum(x.hi), "end");
  }
  return s;
}

struct Series {
  std::vector<double> x, y;
  std::string label;
};

// A polyline per run of finite points; a run of one point is a dot. Non-finite samples are gaps.
std::string Polylines(const Series& s, const Scale& sx, const Scale& sy, const char* colour) {
  std::string out;
  std::vector<std::pair<double, double>> run;
  auto flush = [&]() {
    if (run.size() == 1) {
      out += "<circle cx=\"" + Px(run[0].first) + "\" cy=\"" + Px(run[0].second) +
             "\" r=\"1.5\" fill=\"" + colour + "\"/>";
    } else if (run.size() > 1) {
      out += "<polyline fill=\"none\" stroke=\"" + std::string(colour) +
             "\" stroke-width=\"1.2\" points=\"";
      for (size_t i = 0; i < run.size(); ++i) {
        if (i) out += ' ';
        out += Px(run[i].first) + "," + Px(run[i].second);
      }
      out += "\"/>";
    }
    run.clear();
  };
  const size_t n = std::min(s.x.size(), s.y.size());
  for (size_t i = 0; i < n; ++i) {
    auto px = sx(s.x[i]);
    auto py = sy(s.y[i]);
    if (px && py) {
      run.emplace_back(*px, *py);
    } else {
      flush();
    }
  }
  flush();
  return out;
}

// A line chart of one or more series, optional vertical markers (e.g. keyframes) and legend.
std::string LineChart(const std::string& title, const std::vector<Series>& series,
                      const std::vector<double>& markers, const char* marker_label, bool legend) {
  Range xr, yr;
  for (const Series& s : series) {
    const size_t n = std::min(s.x.size(), s.y.size());
    for (size_t i = 0; i < n; ++i) {
      if (std::isfinite(s.x[i]) && std::isfinite(s.y[i])) {
        xr.Add(s.x[i]);
        yr.Add(s.y[i]);
      }
    }
  }
  for (double m : markers) xr.Add(m);
  const bool no_data = yr.empty();
  xr = xr.Padded();
  yr = yr.Padded();
  const Scale sx(xr.lo, xr.hi, kMarginL, kChartW - kMarginR);
  const Scale sy(yr.lo, yr.hi, kChartH - kMarginB, kMarginT);
  std::string out = SvgOpen(kChartW, kChartH, title);
  out += Frame(xr, yr);
  for (double m : markers) {
    auto px = sx(m);
    if (!px) continue;
    out += SvgLine(*px, kMarginT, *px, kChartH - kMarginB, "#c33", " stroke-dasharray=\"3,2\"");
  }
  if (!markers.empty() && marker_label) {
    out += SvgText(kChartW - kMarginR - 2, kMarginT + 8, marker_label, "end", "#c33");
  }
  for (size_t i = 0; i < series.size(); ++i) out += Polylines(series[i], sx, sy, Colour(i));
  if (legend) {
    for (size_t i = 0; i < series.size(); ++i) {
      const double y = kMarginT + 9 + 10 * static_cast<double>(i);
      out += SvgText(kMarginL + 4, y, series[i].label, "start", Colour(i));
    }
  }
  if (no_data) out += SvgText(kChartW / 2, kChartH / 2, "no finite data", "middle");
  out += "</svg>";
  return out;
}

// Histogram of one dimension: bars from edges/counts, q01 / q99 as labelled vertical lines.
std::string Histogram(const Json& dim) {
  const std::vector<double> edges = AsDoubles(Field(dim, "edges"));
  const std::vector<double> counts = AsDoubles(Field(dim, "counts"));
  const size_t bins = edges.empty() ? 0 : std::min(counts.size(), edges.size() - 1);
  Range xr, yr;
  for (size_t i = 0; i <= bins && i < edges.size(); ++i) xr.Add(edges[i]);
  yr.Add(0);
  for (size_t i = 0; i < bins; ++i) yr.Add(counts[i]);
  const bool no_data = xr.empty();
  xr = xr.Padded();
  yr = yr.Padded();
  const Scale sx(xr.lo, xr.hi, kMarginL, kChartW - kMarginR);
  const Scale sy(yr.lo, yr.hi, kChartH - kMarginB, kMarginT);
  std::string out = SvgOpen(kChartW, kChartH, "histogram " + Text(Field(dim, "name")));
  out += Frame(xr, yr);
  for (size_t i = 0; i < bins; ++i) {
    auto x0 = sx(edges[i]);
    auto x1 = sx(edges[i + 1]);
    auto y0 = sy(0);
    auto y1 = sy(counts[i]);
    if (!x0 || !x1 || !y0 || !y1) continue;
    const double left = std::min(*x0, *x1), w = std::max(std::fabs(*x1 - *x0), 0.5);
    const double top = std::min(*y0, *y1), h = std::fabs(*y0 - *y1);
    out += "<rect x=\"" + Px(left) + "\" y=\"" + Px(top) + "\" width=\"" + Px(w) + "\" height=\"" +
           Px(h) + "\" fill=\"#4e79a7\"/>";
  }
  const std::pair<const char*, const char*> quantiles[] = {{"q01", "start"}, {"q99", "end"}};
  for (const auto& [key, anchor] : quantiles) {
    auto px = sx(AsDouble(Field(dim, key)));
    if (!px) continue;
    out += SvgLine(*px, kMarginT, *px, kChartH - kMarginB, "#e15759", " stroke-width=\"1.5\"");
    const double tx = std::string_view(anchor) == "start" ? *px + 2 : *px - 2;
    out += SvgText(tx, kMarginT + 8, key, anchor, "#e15759");
  }
  if (no_data) out += SvgText(kChartW / 2, kChartH / 2, "no bins", "middle");
  out += "</svg>";
  return out;
}

// Scatter of [[x, y], ...]; `labels` (optional, same length) colours points by category in order
// of first appearance. `square` keeps equal units on both axes (point-cloud previews).
std::string Scatter(const std::string& title, const Json& points, const Json& labels, double w,
                    double h, bool square) {
  std::vector<std::pair<double, double>> p;
  Range xr, yr;
  static const Json kEmpty = Json::array();
  for (const Json& pt : points.is_array() ? points : kEmpty) {
    double x = kNaN, y = kNaN;
    if (pt.is_array() && pt.size() >= 2) {
      x = AsDouble(pt[0]);
      y = AsDouble(pt[1]);
    }
    p.emplace_back(x, y);
    if (std::isfinite(x) && std::isfinite(y)) {
      xr.Add(x);
      yr.Add(y);
    }
  }
  const bool no_data = xr.empty();
  xr = xr.Padded();
  yr = yr.Padded();
  if (square && !no_data) {
    const double cx = xr.lo / 2 + xr.hi / 2, cy = yr.lo / 2 + yr.hi / 2;
    const double half = std::max(xr.hi / 2 - xr.lo / 2, yr.hi / 2 - yr.lo / 2);
    if (std::isfinite(half) && std::isfinite(cx - half) && std::isfinite(cx + half) &&
        std::isfinite(cy - half) && std::isfinite(cy + half)) {
      xr = {cx - half, cx + half};
      yr = {cy - half, cy + half};
    }
  }
  // Points are mapped 6 px inside the frame so that extreme points are not drawn on it.
  const double l = 6, r = w - 6, t = 6, b = h - 6;
  const Scale sx(xr.lo, xr.hi, l + 6, r - 6);
  const Scale sy(yr.lo, yr.hi, b - 6, t + 6);
  std::string out = SvgOpen(w, h, title);
  out += "<rect x=\"" + Px(l) + "\" y=\"" + Px(t) + "\" width=\"" + Px(r - l) + "\" height=\"" +
         Px(b - t) + "\" fill=\"#fafafa\" stroke=\"#bbb\"/>";
  std::vector<std::string> categories;
  const bool labelled = labels.is_array() && labels.size() == p.size();
  for (size_t i = 0; i < p.size(); ++i) {
    auto px = sx(p[i].first);
    auto py = sy(p[i].second);
    if (!px || !py) continue;
    size_t c = 0;
    if (labelled) {
      const std::string name = Text(labels[i]);
      auto it = std::find(categories.begin(), categories.end(), name);
      c = static_cast<size_t>(it - categories.begin());
      if (it == categories.end()) categories.push_back(name);
    }
    out += "<circle cx=\"" + Px(*px) + "\" cy=\"" + Px(*py) + "\" r=\"1.8\" fill=\"" + Colour(c) +
           "\"/>";
  }
  for (size_t c = 0; c < categories.size(); ++c) {
    out += SvgText(l + 4, t + 10 + 10 * static_cast<double>(c), categories[c], "start", Colour(c));
  }
  if (no_data) out += SvgText(w / 2, h / 2, "no finite points", "middle");
  out += "</svg>";
  return out;
}

std::string Figure(const std::string& svg, const std::string& caption_html) {
  return "<figure>" + svg + "<figcaption>" + caption_html + "</figcaption></figure>";
}

// ---- page sections ------------------------------------------------------------------------------

constexpr const char* kStyle = R"(<style>
body{font-family:sans-serif;margin:1.5em;color:#222;max-width:1400px}
h1{margin-bottom:.2em}h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:1.6em}
h3{margin:1.2em 0 .3em}
table{border-collapse:collapse;margin:.4em 0 1em}td,th{border:1px solid #ccc;padding:2px 6px;
text-align:left;vertical-align:top;font-size:13px}th{background:#f0f0f0}td.n{text-align:right}
.sev{padding:0 6px;border-radius:3px;color:#fff;font-size:12px;white-space:nowrap}
.sev-error{background:#c0392b}.sev-warning{background:#d68910}.sev-info{background:#2e86c1}
.sev-other{background:#777}
.gate{padding:.6em 1em;font-size:1.3em;font-weight:bold;border-radius:4px;color:#fff}
.gate-pass{background:#27ae60}.gate-fail{background:#c0392b}.gate-none{background:#777}
.stats{display:flex;flex-wrap:wrap;gap:.6em;margin:.8em 0}
.stat{border:1px solid #ccc;border-radius:4px;padding:.3em .8em;min-width:6em;font-size:13px}
.stat b{display:block;font-size:1.6em}.stat.bad b{color:#c0392b}.stat.warn b{color:#b9770e}
p.sub{color:#555;font-size:13px;margin:.3em 0}
table.findings td.msg{max-width:640px}
details.clean{margin:.6em 0 1em;font-size:13px}details.clean>summary{cursor:pointer;color:#444}
details>summary{cursor:pointer}
figure{display:inline-block;margin:4px;vertical-align:top}figcaption{font-size:12px;color:#444}
svg.chart{font-size:9px;font-family:sans-serif}
img.thumb{max-width:240px;max-height:180px;border:1px solid #ccc}
section.episode{border-top:2px solid #ddd;margin-top:1em}
code{background:#f4f4f4;padding:0 3px;font-size:12px;word-break:break-all}
nav a{margin-right:1em}.none{color:#888;font-style:italic}
</style>)";

const char* kNone = "<span class=\"none\">none</span>";

std::string EpisodeAnchor(int64_t ordinal) { return "ep-" + std::to_string(ordinal); }

// What every section needs to know about the others: which ordinals have an episode section (the
// report keeps the worst report.episodes; ingest's failures, at negative ordinals, have none), so
// that a link never points at a section the page does not have.
struct Page {
  std::set<int64_t> sections;
};

// The escaped id, linked to its episode section when the page has one.
std::string EpisodeLink(const Json& episode_id, const Json& ordinal, const Page& page) {
  const std::string label = episode_id.is_null() ? Text(ordinal) : Text(episode_id);
  if (auto o = AsInt(ordinal); o && page.sections.count(*o)) {
    return "<a href=\"#" + EpisodeAnchor(*o) + "\">" + Esc(label) + "</a>";
  }
  return Esc(label);
}

int64_t IntOr(const Json& v, int64_t fallback) { return AsInt(v).value_or(fallback); }

// "1 episode", "3 episodes".
std::string Plural(int64_t n, const char* one, const char* many) {
  return std::to_string(n) + " " + (n == 1 ? one : many);
}

// Worse first: error, warning, info, anything else.
int SeverityRank(const Json& sev) {
  const std::string s = sev.is_string() ? sev.get<std::string>() : "";
  if (s == "error") return 3;
  if (s == "warning") return 2;
  if (s == "info") return 1;
  return 0;
}

// A finding's step; -1 is the episode as a whole.
std::string StepText(const Json& step) {
  if (IntOr(step, 0) < 0) return "<span class=\"none\">whole</span>";
  return EscText(step);
}

std::string CheckAnchor(const Json& name) { return "check-" + Esc(Text(name)); }

// The verdict first: the gate banner, the counts a reader came for, what was checked.
void RenderGate(const Json& report, std::string& out) {
  const Json& gate = Field(report, "gate");
  const Json& passed = Field(gate, "passed");
  out += "<section id=\"gate\">";
  if (passed.is_boolean()) {
    const bool ok = passed.get<bool>();
    out += std::string("<div class=\"gate ") + (ok ? "gate-pass\">PASSED" : "gate-fail\">FAILED");
  } else {
    out += "<div class=\"gate gate-none\">no gate result";
  }
  if (!Field(gate, "reason").is_null()) out += ": " + EscText(Field(gate, "reason"));
  out += "</div><div class=\"stats\">";
  const Json& summary = Field(report, "summary");
  // {key, label, class when > 0}
  const std::tuple<const char*, const char*, const char*> stats[] = {
      {"errors", "errors", "bad"},
      {"warnings", "warnings", "warn"},
      {"infos", "infos", ""},
      {"episodes_with_errors", "episodes with errors", "bad"},
      {"quarantined", "quarantined", "bad"}};
  for (const auto& [key, label, cls] : stats) {
    const Json& v = Field(summary, key);
    const bool hot = IntOr(v, 0) > 0 && *cls;
    out += std::string("<div class=\"stat") + (hot ? std::string(" ") + cls : "") + "\"><b>" +
           (v.is_null() ? std::string(kNone) : EscText(v)) + "</b>" + label + "</div>";
  }
  out += "</div>";
  const Json& ds = Field(report, "dataset");
  std::string checked = EscText(Field(ds, "episodes")) + " episodes checked";
  if (IntOr(Field(ds, "failed_to_read"), 0) > 0) {
    checked += ", " + EscText(Field(ds, "failed_to_read")) + " failed to read";
  }
  if (!Field(ds, "steps").is_null()) checked += ", " + EscText(Field(ds, "steps")) + " steps";
  out += "<p class=\"sub\">" + (ds.is_object() ? checked : std::string(kNone)) +
         " &middot; gate limits: ";
  bool first = true;
  for (const char* key : {"max_errors", "max_error_fraction"}) {
    const Json& v = Field(gate, key);
    out += std::string(first ? "" : ", ") + key + " " + (v.is_null() ? kNone : EscText(v));
    first = false;
  }
  out += " (-1: off)</p></section>";
}

// The checks that found something, worst first (severity, then episodes and findings affected),
// as one table; the rest in one collapsed line; then each finding check's worst findings.
void RenderChecks(const Json& report, const Page& page, std::string& out) {
  const Json& checks = Items(report, "checks");
  out += "<section id=\"checks\"><h2>Findings</h2>";
  if (checks.empty()) {
    out += "<p>checks: " + std::string(kNone) + "</p></section>";
    return;
  }
  std::vector<const Json*> found, clean, disabled;
  for (const Json& c : checks) {
    if (IntOr(Field(c, "findings"), 0) > 0) {
      found.push_back(&c);
    } else if (Field(c, "enabled").is_boolean() && !Field(c, "enabled").get<bool>()) {
      disabled.push_back(&c);
    } else {
      clean.push_back(&c);
    }
  }
  // Stable: equal checks keep the report's (documented) check order.
  std::stable_sort(found.begin(), found.end(), [](const Json* a, const Json* b) {
    const int ra = SeverityRank(Field(*a, "severity")), rb = SeverityRank(Field(*b, "severity"));
    if (ra != rb) return ra > rb;
    const int64_t ea = IntOr(Field(*a, "episodes"), 0), eb = IntOr(Field(*b, "episodes"), 0);
    if (ea != eb) return ea > eb;
    return IntOr(Field(*a, "findings"), 0) > IntOr(Field(*b, "findings"), 0);
  });
  if (found.empty()) {
    out += "<p>No check has a finding.</p>";
  } else {
    out +=
        "<table class=\"findings\"><tr><th>check</th><th>severity</th><th>episodes</th>"
        "<th>findings</th><th>first listed finding</th></tr>";
    for (const Json* c : found) {
      const Json& worst = Items(*c, "worst");
      std::string first = kNone;
      if (!worst.empty()) {
        const Json& w = worst[0];
        first = EpisodeLink(Field(w, "episode"), Field(w, "ordinal"), page);
        if (IntOr(Field(w, "step"), -1) >= 0) first += ", step " + EscText(Field(w, "step"));
        first += ": " + EscText(Field(w, "message"));
      }
      out += "<tr><td><a href=\"#" + CheckAnchor(Field(*c, "name")) + "\">" +
             EscText(Field(*c, "name")) + "</a></td><td>" + Badge(Field(*c, "severity")) +
             "</td><td class=\"n\">" + EscText(Field(*c, "episodes")) + "</td><td class=\"n\">" +
             EscText(Field(*c, "findings")) + "</td><td class=\"msg\">" + first + "</td></tr>";
    }
    out += "</table>";
  }
  // One line for everything that found nothing; opened, what each of them checks.
  if (!clean.empty() || !disabled.empty()) {
    out += "<details class=\"clean\" id=\"checks-clean\"><summary>";
    std::vector<std::pair<const char*, const std::vector<const Json*>*>> groups;
    if (!clean.empty()) groups.push_back({"without findings", &clean});
    if (!disabled.empty()) groups.push_back({"disabled", &disabled});
    for (size_t g = 0; g < groups.size(); ++g) {
      const auto& [label, list] = groups[g];
      out += std::string(g ? "; " : "") + "<b>" + std::to_string(list->size()) + " " +
             (list->size() == 1 ? "check " : "checks ") + label + "</b>: ";
      for (size_t i = 0; i < list->size(); ++i) {
        out += (i ? ", " : "") + EscText(Field(*(*list)[i], "name"));
      }
    }
    out +=
        "</summary><table><tr><th>check</th><th>severity</th><th>what it looks for</th>"
        "<th>threshold</th></tr>";
    for (const auto& group : groups) {
      for (const Json* c : *group.second) {
        const Json& threshold = Field(*c, "threshold");
        const bool no_threshold =
            threshold.is_null() || (threshold.is_object() && threshold.empty());
        out +=
            "<tr><td>" + EscText(Field(*c, "name")) + "</td><td>" + Badge(Field(*c, "severity")) +
            "</td><td>" + EscText(Field(*c, "description")) + "</td><td>" +
            (no_threshold
                 ? std::string(kNone)
                 : "<code>" + Esc(threshold.dump(-1, ' ', false, Json::error_handler_t::replace)) +
                       "</code>") +
            "</td></tr>";
      }
    }
    out += "</table></details>";
  }
  for (const Json* c : found) {
    const Json& threshold = Field(*c, "threshold");
    const bool no_threshold = threshold.is_null() || (threshold.is_object() && threshold.empty());
    out += "<section class=\"check\" id=\"" + CheckAnchor(Field(*c, "name")) + "\"><h3>" +
           EscText(Field(*c, "name")) + " " + Badge(Field(*c, "severity")) + "</h3>";
    out += "<p class=\"sub\">" + EscText(Field(*c, "description")) + " &middot; " +
           Plural(IntOr(Field(*c, "findings"), 0), "finding", "findings") + " in " +
           Plural(IntOr(Field(*c, "episodes"), 0), "episode", "episodes");
    if (!no_threshold) {
      out += " &middot; threshold <code>" +
             Esc(threshold.dump(-1, ' ', false, Json::error_handler_t::replace)) + "</code>";
    }
    out += "</p>";
    const Json& worst = Items(*c, "worst");
    if (!worst.empty()) {
      const int64_t total = IntOr(Field(*c, "findings"), 0);
      if (total > static_cast<int64_t>(worst.size())) {
        out += "<p class=\"sub\">" + std::to_string(worst.size()) + " of " + std::to_string(total) +
               " findings listed; every one is in validate/findings.jsonl</p>";
      }
      out += "<table><tr><th>episode</th><th>step</th><th>value</th><th>message</th></tr>";
      for (const Json& w : worst) {
        out += "<tr><td>" + EpisodeLink(Field(w, "episode"), Field(w, "ordinal"), page) +
               "</td><td class=\"n\">" + StepText(Field(w, "step")) + "</td><td class=\"n\">" +
               EscText(Field(w, "value")) + "</td><td>" + EscText(Field(w, "message")) +
               "</td></tr>";
      }
      out += "</table>";
    }
    out += "</section>";
  }
  out += "</section>";
}

void RenderQuarantine(const Json& report, const Page& page, std::string& out) {
  const Json& q = Field(report, "quarantine");
  out += "<section id=\"quarantine\"><h2>Quarantine</h2>";
  const Json& enabled = Field(q, "enabled");
  const Json& eps = Items(q, "episodes");
  if (eps.empty()) {
    out += "<p>No episode has an error finding";
    if (enabled.is_boolean()) {
      out += enabled.get<bool>() ? " (validate.quarantine is on)" : " (validate.quarantine is off)";
    }
    out += ".</p></section>";
    return;
  }
  if (enabled.is_boolean() && enabled.get<bool>()) {
    out += "<p>" + Plural(static_cast<int64_t>(eps.size()), "episode has", "episodes have") +
           " error findings and " + (eps.size() == 1 ? "is" : "are") +
           " left out of assembly (validate.quarantine is on):</p>";
  } else if (enabled.is_boolean()) {
    out += "<p>" + Plural(static_cast<int64_t>(eps.size()), "episode has", "episodes have") +
           " error findings; validate.quarantine is off, so assembly keeps them:</p>";
  } else {
    out += "<p>episodes with error findings:</p>";
  }
  out += "<table><tr><th>episode</th><th>reasons</th></tr>";
  for (const Json& e : eps) {
    out += "<tr><td>" + EpisodeLink(Field(e, "episode"), Field(e, "ordinal"), page) + "</td><td>";
    const Json& reasons = Items(e, "reasons");
    if (reasons.empty()) out += kNone;
    for (size_t i = 0; i < reasons.size(); ++i) out += (i ? "<br>" : "") + EscText(reasons[i]);
    out += "</td></tr>";
  }
  out += "</table></section>";
}

void RenderDataset(const Json& report, std::string& out) {
  const Json& ds = Field(report, "dataset");
  out += "<section id=\"dataset\"><h2>Dataset</h2><table>";
  const std::pair<const char*, const char*> rows[] = {
      {"name", "name"},   {"episodes", "episodes"}, {"failed_to_read", "failed to read"},
      {"steps", "steps"}, {"cameras", "cameras"},   {"control_rate_hz", "control rate"}};
  for (const auto& [key, label] : rows) {
    const Json& v = Field(ds, key);
    std::string cell;
    if (v.is_null()) {
      cell = kNone;
    } else if (v.is_array()) {
      for (size_t i = 0; i < v.size(); ++i) cell += (i ? ", " : "") + EscText(v[i]);
      if (v.empty()) cell = kNone;
    } else {
      cell = EscText(v);
      if (std::string_view(key) == "control_rate_hz") cell += " Hz";
    }
    out += "<tr><th>" + std::string(label) + "</th><td>" + cell + "</td></tr>";
  }
  out += "</table><h3>Instructions</h3>";
  const Json& instr = Items(ds, "instructions");
  if (instr.empty()) {
    out += "<p>" + std::string(kNone) + "</p>";
  } else {
    out += "<details><summary>" +
           Plural(static_cast<int64_t>(instr.size()), "distinct instruction",
                  "distinct instructions") +
           "</summary><table><tr><th>instruction</th><th>episodes</th></tr>";
    for (const Json& in : instr) {
      const Json& text = in.is_object() ? Field(in, "text") : in;
      out +=
          "<tr><td>" + EscText(text) + "</td><td>" + EscText(Field(in, "episodes")) + "</td></tr>";
    }
    out += "</table></details>";
  }
  out += "</section>";
}

void RenderHistograms(const Json& report, std::string& out) {
  const Json& h = Field(report, "histograms");
  out += "<section id=\"histograms\"><h2>Histograms</h2>";
  for (const char* group : {"state", "action"}) {
    const Json& dims = Items(h, group);
    out += "<h3>" + std::string(group) + "</h3>";
    if (dims.empty()) {
      out += "<p>" + std::string(kNone) + "</p>";
      continue;
    }
    for (const Json& d : dims) {
      const std::string caption = EscText(Field(d, "name")) + " &mdash; min " +
                                  EscText(Field(d, "min")) + ", max " + EscText(Field(d, "max")) +
                                  ", q01 " + EscText(Field(d, "q01")) + ", q99 " +
                                  EscText(Field(d, "q99"));
      out += Figure(Histogram(d), caption);
    }
  }
  out += "</section>";
}

// One diagnostics block (the states', or one latent modality's).
void RenderOneDiagnostics(const Json& d, const std::string& id, const std::string& heading,
                          std::string& out) {
  out += "<section id=\"" + id + "\"><h2>" + heading + "</h2>";
  if (!d.is_object()) {
    out += "<p>" + std::string(kNone) + "</p></section>";
    return;
  }
  out += "<p>modality: " + EscText(Field(d, "modality")) +
         ", horizon: " + EscText(Field(d, "horizon")) + "</p>";
  if (Field(d, "skipped_because").is_string()) {
    out += "<p>" + EscText(Field(d, "episodes_skipped")) + " episode(s) skipped: " +
           EscText(Field(d, "skipped_because")) + "</p>";
  }
  const Json& rows = Items(d, "rows");
  size_t ks = 0;
  for (const Json& r : rows) ks = std::max(ks, Items(r, "mean_distance").size());
  if (auto h = AsInt(Field(d, "horizon")); h && *h > 0 && *h < 1000) {
    ks = std::max(ks, static_cast<size_t>(*h));
  }
  if (rows.empty()) {
    out += "<p>rows: " + std::string(kNone) + "</p>";
  } else {
    out += "<table><tr><th>policy</th>";
    for (size_t k = 1; k <= ks; ++k) out += "<th>k=" + std::to_string(k) + "</th>";
    out += "<th>samples</th></tr>";
    std::vector<Series> series;
    for (const Json& r : rows) {
      out += "<tr><td>" + EscText(Field(r, "policy")) + "</td>";
      const Json& md = Items(r, "mean_distance");
      Series s;
      s.label = Text(Field(r, "policy"));
      for (size_t k = 0; k < ks; ++k) {
        out += "<td>" + (k < md.size() ? EscText(md[k]) : std::string(kNone)) + "</td>";
        if (k < md.size()) {
          s.x.push_back(static_cast<double>(k + 1));
          s.y.push_back(AsDouble(md[k]));
        }
      }
      const Json& pairs = Items(r, "pairs");
      out += "<td>" + (Field(r, "samples").is_null() && !pairs.empty() ? EscText(pairs[0])
                                                                       : EscText(Field(r, "samples"))) +
             "</td></tr>";
      series.push_back(std::move(s));
    }
    out += "</table>";
    out += Figure(LineChart("mean distance vs k", series, {}, nullptr, true),
                  "mean distance between a slow step and its k-th future target, per policy");
  }
  const Json& pca = Field(d, "pca");
  if (pca.is_object()) {
    std::string ev;
    const Json& ratios = Items(pca, "explained_variance_ratio");
    for (size_t i = 0; i < ratios.size(); ++i) {
      ev += (i ? ", " : "") + std::string("PC") + std::to_string(i + 1) + " " + EscText(ratios[i]);
    }
    out += Figure(
        Scatter("PCA", Field(pca, "points"), Field(pca, "labels"), kChartW, kChartW * 0.75, false),
        "PCA of targets; explained variance ratio: " + (ev.empty() ? kNone : ev));
  } else {
    out += "<p>PCA: " + std::string(kNone) + "</p>";
  }
  out += "</section>";
}

// The distribution of the action-consistency residuals per declared (state, action) pair.
void RenderConsistency(const Json& report, std::string& out) {
  const Json& c = Field(report, "consistency");
  if (!c.is_object()) return;
  out += "<section id=\"consistency\"><h2>Action consistency</h2><p>relation: " +
         EscText(Field(c, "kind")) +
         " (residual = action - observed state change, or - next state)</p><table><tr>"
         "<th>state</th><th>action</th><th>rows</th><th>mean</th><th>std</th><th>min</th>"
         "<th>q01</th><th>q99</th><th>max</th></tr>";
  for (const Json& p : Items(c, "pairs")) {
    out += "<tr>";
    for (const char* k : {"state", "action", "rows", "mean", "std", "min", "q01", "q99", "max"}) {
      out += "<td>" + EscText(Field(p, k)) + "</td>";
    }
    out += "</tr>";
  }
  out += "</table></section>";
}

// The geometry stage's summary (predicted depth): how much fell below the confidence threshold,
// and each episode and camera's scale with its source and residual (the first 100).
void RenderPredictedGeometry(const Json& report, std::string& out) {
  const Json& g = Field(report, "predicted_geometry");
  if (!g.is_object()) return;
  out += "<section id=\"predicted-geometry\"><h2>Predicted geometry</h2><p>episodes " +
         EscText(Field(g, "episodes")) + ", failed " + EscText(Field(g, "failed")) + ", frames " +
         EscText(Field(g, "frames")) + ", pixels below the confidence threshold " +
         EscText(Field(g, "low_confidence_fraction")) + " (fraction), frames with more than half " +
         EscText(Field(g, "frames_mostly_low_confidence")) + ", passes aligned " +
         EscText(Field(g, "passes_aligned")) + "</p><table><tr><th>episode</th><th>camera</th>"
         "<th>scale</th><th>source</th><th>residual</th><th>passes</th><th>alignment rms</th>"
         "<th>low confidence</th></tr>";
  for (const Json& p : Items(g, "scales_preview")) {
    out += "<tr>";
    for (const char* k : {"id", "camera", "scale", "scale_source", "scale_residual", "passes",
                          "alignment_rms_max", "low_confidence_fraction"}) {
      out += "<td>" + EscText(Field(p, k)) + "</td>";
    }
    out += "</tr>";
  }
  out += "</table>";
  for (const Json& f : Items(g, "failed_preview")) {
    out += "<p>failed: " + EscText(Field(f, "id")) + ": " + EscText(Field(f, "error")) + "</p>";
  }
  out += "</section>";
}

// The calibrate stage's verdicts: per episode and camera (the first 100) the change from the
// prior, the inlier residual and the verdict with its reasons; previews are in DIR/calibrate/.
void RenderCalibration(const Json& report, std::string& out) {
  const Json& g = Field(report, "calibration");
  if (!g.is_object()) return;
  out += "<section id=\"calibration\"><h2>Camera calibration</h2><p>episodes " +
         EscText(Field(g, "episodes")) + ", failed " + EscText(Field(g, "failed")) +
         ", cameras ok " + EscText(Field(g, "cameras_ok")) + ", degenerate " +
         EscText(Field(g, "cameras_degenerate")) + ", failed " +
         EscText(Field(g, "cameras_failed")) +
         " (only ok cameras get the refined extrinsic; overlays in calibrate/previews/)</p>"
         "<table><tr><th>episode</th><th>camera</th><th>verdict</th><th>change (mm)</th>"
         "<th>change (deg)</th><th>inlier rms (mm)</th><th>inlier fraction</th>"
         "<th>robot points</th><th>1-sigma rot (deg)</th><th>1-sigma trans (mm)</th>"
         "<th>reasons</th></tr>";
  for (const Json& p : Items(g, "cameras_preview")) {
    out += "<tr>";
    for (const char* k : {"id", "camera", "verdict", "change_mm", "change_deg", "rms_mm",
                          "inlier_fraction", "robot_points", "rotation_std_deg",
                          "translation_std_mm", "reasons"}) {
      out += "<td>" + EscText(Field(p, k)) + "</td>";
    }
    out += "</tr>";
  }
  out += "</table>";
  for (const Json& f : Items(g, "failed_preview")) {
    out += "<p>failed: " + EscText(Field(f, "id")) + ": " + EscText(Field(f, "error")) + "</p>";
  }
  out += "</section>";
}

void RenderDiagnostics(const Json& report, std::string& out) {
  RenderCalibration(report, out);
  RenderPredictedGeometry(report, out);
  RenderConsistency(report, out);
  RenderOneDiagnostics(Field(report, "diagnostics"), "diagnostics",
                       "Stride / keyframe diagnostics", out);
  const Json& latents = Items(report, "latent_diagnostics");
  for (size_t i = 0; i < latents.size(); ++i) {
    RenderOneDiagnostics(latents[i], "diagnostics-" + std::to_string(i),
                         "Stride / keyframe diagnostics: " + Text(Field(latents[i], "modality")) +
                             " latents",
                         out);
  }
}

// One chart per dimension of traces[group] ({"names": [...], "values": [[dim0...], ...]}).
void RenderTraceGroup(const Json& traces, const char* group, const std::vector<double>& steps,
                      std::string& out) {
  const Json& g = Field(traces, group);
  const Json& values = Items(g, "values");
  const Json& names = Items(g, "names");
  out += "<h4>" + std::string(group) + "</h4>";
  if (values.empty()) {
    out += "<p>" + std::string(kNone) + "</p>";
    return;
  }
  for (size_t d = 0; d < values.size(); ++d) {
    Series s;
    s.y = AsDoubles(values[d]);
    s.x = steps;
    if (s.x.size() < s.y.size()) {
      for (size_t i = s.x.size(); i < s.y.size(); ++i) s.x.push_back(static_cast<double>(i));
    }
    const std::string name = d < names.size() ? Text(names[d]) : "dim " + std::to_string(d);
    s.label = name;
    out += Figure(LineChart(std::string(group) + " " + name, {s}, {}, nullptr, false), Esc(name));
  }
}

void RenderEpisode(const Json& ep, size_t index, std::string& out) {
  const int64_t ordinal = AsInt(Field(ep, "ordinal")).value_or(static_cast<int64_t>(index));
  // Named by id: the ordinal (its line in ingest's output) is not the id's number once an
  // earlier episode failed to ingest.
  out += "<section class=\"episode\" id=\"" + EpisodeAnchor(ordinal) + "\"><h3>" +
         EscText(Field(ep, "id")) + "</h3>";
  out += "<p class=\"sub\">ordinal " + std::to_string(ordinal) +
         " &middot; steps: " + EscText(Field(ep, "steps")) +
         " &middot; errors: " + EscText(Field(ep, "errors")) +
         " &middot; warnings: " + EscText(Field(ep, "warnings")) +
         "<br>instruction: " + EscText(Field(ep, "instruction")) + "</p>";

  const Json& findings = Items(ep, "findings");
  out += "<h4>findings</h4>";
  if (findings.empty()) {
    out += "<p>" + std::string(kNone) + "</p>";
  } else {
    // Worst first: a warning is not hidden below a run of infos.
    std::vector<const Json*> sorted;
    for (const Json& f : findings) sorted.push_back(&f);
    std::stable_sort(sorted.begin(), sorted.end(), [](const Json* a, const Json* b) {
      return SeverityRank(Field(*a, "severity")) > SeverityRank(Field(*b, "severity"));
    });
    out += "<ul>";
    for (const Json* fp : sorted) {
      const Json& f = *fp;
      out += "<li>" + Badge(Field(f, "severity")) + " " + EscText(Field(f, "check"));
      if (IntOr(Field(f, "step"), 0) >= 0) out += ", step " + EscText(Field(f, "step"));
      out += ": " + EscText(Field(f, "message")) + "</li>";
    }
    out += "</ul>";
  }

  const Json& traces = Field(ep, "traces");
  std::vector<double> keyframes = AsDoubles(Field(ep, "keyframes"));
  out += "<details open><summary>traces</summary>";
  if (!traces.is_object()) {
    out += "<p>" + std::string(kNone) + "</p>";
  } else {
    const std::vector<double> steps = AsDoubles(Field(traces, "steps"));
    RenderTraceGroup(traces, "state", steps, out);
    RenderTraceGroup(traces, "action", steps, out);
    out += "<h4>gripper_open and keyframes</h4>";
    const Json& grip = Field(traces, "gripper_open");
    if (grip.is_array()) {
      Series s;
      s.y = AsDoubles(grip);
      s.x = steps;
      for (size_t i = s.x.size(); i < s.y.size(); ++i) s.x.push_back(static_cast<double>(i));
      s.label = "gripper_open";
      out += Figure(LineChart("gripper_open", {s}, keyframes, "keyframes", false),
                    "gripper_open; dashed: keyframes");
    } else {
      out += "<p>gripper_open: " + std::string(kNone) + "</p>";
    }
  }
  out += "</details>";
  out += "<p>keyframes: ";
  if (keyframes.empty()) out += kNone;
  for (size_t i = 0; i < keyframes.size(); ++i) out += (i ? ", " : "") + Num(keyframes[i]);
  out += "</p>";

  const Json& thumbs = Items(ep, "thumbnails");
  if (!thumbs.empty()) {
    out += "<details open><summary>thumbnails</summary>";
    for (const Json& t : thumbs) {
      const std::string caption =
          "step " + EscText(Field(t, "step")) + " &middot; " + EscText(Field(t, "camera"));
      const Json& uri = Field(t, "data_uri");
      // Only embedded images: any other URI would be a network (or file) reference.
      if (uri.is_string() && uri.get<std::string>().rfind("data:image/", 0) == 0) {
        out += "<figure><img class=\"thumb\" alt=\"" + caption + "\" src=\"" +
               Esc(uri.get<std::string>()) + "\"><figcaption>" + caption + "</figcaption></figure>";
      } else {
        out += "<figure><span class=\"none\">not a data: image URI</span><figcaption>" + caption +
               "</figcaption></figure>";
      }
    }
    out += "</details>";
  }

  const Json& clouds = Items(ep, "clouds");
  if (!clouds.empty()) {
    out += "<details open><summary>point clouds</summary>";
    for (const Json& c : clouds) {
      const std::string step = Text(Field(c, "step"));
      out += Figure(Scatter("cloud at step " + step, Field(c, "points"), Json(), kCloudSize,
                            kCloudSize, true),
                    "cloud, step " + Esc(step) + " (" + std::to_string(Items(c, "points").size()) +
                        " points)");
    }
    out += "</details>";
  }
  out += "</section>";
}

void RenderEpisodes(const Json& report, const Page& page, std::string& out) {
  const Json& eps = Items(report, "episodes");
  out += "<section id=\"episodes\"><h2>Episodes</h2>";
  if (eps.empty()) {
    out += "<p>" + std::string(kNone) + "</p></section>";
    return;
  }
  out += "<p class=\"sub\">" + Plural(static_cast<int64_t>(eps.size()), "episode", "episodes") +
         " shown (validate.report.episodes: the worst first, then in ingest order)</p>";
  out +=
      "<table><tr><th>episode</th><th>ordinal</th><th>steps</th><th>errors</th>"
      "<th>warnings</th></tr>";
  for (size_t i = 0; i < eps.size(); ++i) {
    const Json& ep = eps[i];
    const int64_t ordinal = AsInt(Field(ep, "ordinal")).value_or(static_cast<int64_t>(i));
    out += "<tr><td>" + EpisodeLink(Field(ep, "id"), Json(ordinal), page) +
           "</td><td class=\"n\">" + std::to_string(ordinal) + "</td><td class=\"n\">" +
           EscText(Field(ep, "steps")) + "</td><td class=\"n\">" + EscText(Field(ep, "errors")) +
           "</td><td class=\"n\">" + EscText(Field(ep, "warnings")) + "</td></tr>";
  }
  out += "</table>";
  for (size_t i = 0; i < eps.size(); ++i) RenderEpisode(eps[i], i, out);
  out += "</section>";
}

}  // namespace

std::string RenderReportHtml(const Json& report) {
  const Json& title_json = Field(report, "title");
  const std::string title = Esc(title_json.is_null() ? "lastcot validation" : Text(title_json));
  std::string out;
  out.reserve(1 << 16);
  out += "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>" + title +
         "</title>";
  out += kStyle;
  out += "</head><body><h1>" + title + "</h1>";
  // Sections link to episode sections by ordinal; the same fallback as RenderEpisode.
  Page page;
  const Json& eps = Items(report, "episodes");
  for (size_t i = 0; i < eps.size(); ++i) {
    page.sections.insert(AsInt(Field(eps[i], "ordinal")).value_or(static_cast<int64_t>(i)));
  }
  out +=
      "<nav><a href=\"#gate\">gate</a><a href=\"#checks\">findings</a>"
      "<a href=\"#quarantine\">quarantine</a><a href=\"#dataset\">dataset</a>"
      "<a href=\"#histograms\">histograms</a><a href=\"#diagnostics\">diagnostics</a>"
      "<a href=\"#episodes\">episodes</a></nav>";
  // What is wrong first, then what the data looks like, then the episodes.
  RenderGate(report, out);
  RenderChecks(report, page, out);
  RenderQuarantine(report, page, out);
  RenderDataset(report, out);
  RenderHistograms(report, out);
  RenderDiagnostics(report, out);
  RenderEpisodes(report, page, out);
  out += "</body></html>\n";
  return out;
}

}  // namespace lastcot
