#include "stages/validate/report_html.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <cctype>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <limits>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <sstream>
#include <string>
#include <vector>

namespace lastcot {
namespace {

namespace fs = std::filesystem;

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kInf = std::numeric_limits<double>::infinity();

// Hostile text that must come out escaped.
const char* kEvilId = "bridge/<script>alert(1)</script>&co/3";
const char* kEvilInstruction = "put <b>carrot</b> & \"plate\" <script>x()</script>";
const char* kEvilMessage = "state x is NaN <script>y()</script> see http://example.com";

std::string Base64(const std::vector<unsigned char>& bytes) {
  static const char* kAlphabet = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
  std::string out;
  for (size_t i = 0; i < bytes.size(); i += 3) {
    uint32_t v = static_cast<uint32_t>(bytes[i]) << 16;
    if (i + 1 < bytes.size()) v |= static_cast<uint32_t>(bytes[i + 1]) << 8;
    if (i + 2 < bytes.size()) v |= bytes[i + 2];
    out += kAlphabet[(v >> 18) & 63];
    out += kAlphabet[(v >> 12) & 63];
    out += i + 1 < bytes.size() ? kAlphabet[(v >> 6) & 63] : '=';
    out += i + 2 < bytes.size() ? kAlphabet[v & 63] : '=';
  }
  return out;
}

// A real 32x24 PNG gradient as a data: URI.
std::string PngDataUri() {
  cv::Mat img(24, 32, CV_8UC3);
  for (int y = 0; y < img.rows; ++y) {
    for (int x = 0; x < img.cols; ++x) {
      img.at<cv::Vec3b>(y, x) =
          cv::Vec3b(static_cast<uint8_t>(x * 8), static_cast<uint8_t>(y * 10), 128);
    }
  }
  std::vector<unsigned char> png;
  cv::imencode(".png", img, png);
  return "data:image/png;base64," + Base64(png);
}

Json Dim(const std::string& name, double lo, double hi) {
  Json edges = Json::array(), counts = Json::array();
  for (int i = 0; i <= 10; ++i) edges.push_back(lo + (hi - lo) * i / 10.0);
  for (int i = 0; i < 10; ++i) counts.push_back((i * 7) % 5 + 1);
  return {{"name", name},
          {"edges", edges},
          {"counts", counts},
          {"q01", lo + 0.1 * (hi - lo)},
          {"q99", lo + 0.9 * (hi - lo)},
          {"min", lo},
          {"max", hi}};
}

Json Episode(int ordinal, const std::string& id, const std::string& instruction, bool bad) {
  const int n = 10;
  Json steps = Json::array(), x = Json::array(), y = Json::array(), a = Json::array(),
       grip = Json::array();
  for (int i = 0; i < n; ++i) {
    steps.push_back(i);
    x.push_back(std::sin(i * 0.5));
    y.push_back(bad && i == 4 ? Json(kNaN) : Json(std::cos(i * 0.3)));
    a.push_back(bad && i == 6 ? Json(nullptr) : Json(0.25));  // constant (degenerate range)
    grip.push_back(i < 3 || i > 7 ? 1 : 0);
  }
  Json cloud = Json::array();
  for (int i = 0; i < 50; ++i) cloud.push_back({std::cos(i * 0.4) * i, std::sin(i * 0.4) * i});
  if (bad) cloud.push_back({kInf, 1.0});
  Json ep = {
      {"id", id},
      {"ordinal", ordinal},
      {"steps", n},
      {"instruction", instruction},
      {"errors", bad ? 1 : 0},
      {"warnings", 0},
      {"findings", bad ? Json::array({{{"check", "nonfinite"},
                                       {"severity", "error"},
                                       {"step", 4},
                                       {"message", kEvilMessage}}})
                       : Json::array()},
      {"traces",
       {{"steps", steps},
        {"state", {{"names", {"x", "y"}}, {"values", {x, y}}}},
        {"action", {{"names", {"a0"}}, {"values", {a}}}},
        {"gripper_open", grip}}},
      {"keyframes", {3, 9}},
      {"thumbnails",
       {{{"step", 3}, {"camera", "primary"}, {"data_uri", PngDataUri()}},
        {{"step", 9}, {"camera", "secondary"}, {"data_uri", "https://example.com/x.jpg"}}}},
      {"clouds", {{{"step", 3}, {"points", cloud}}}},
  };
  return ep;
}

Json RichReport() {
  Json report = {
      {"title", "lastcot validation: bridge"},
      {"dataset",
       {{"name", "bridge"},
        {"episodes", 2},
        {"failed_to_read", 0},
        {"steps", 20},
        {"cameras", {"primary", "secondary"}},
        {"control_rate_hz", 5.0},
        {"instructions",
         {{{"text", kEvilInstruction}, {"episodes", 1}},
          {{"text", "open drawer"}, {"episodes", 1}}}}}},
      {"summary",
       {{"errors", 2},
        {"warnings", 5},
        {"infos", 1},
        {"episodes_with_errors", 1},
        {"quarantined", 1}}},
      {"gate",
       {{"max_errors", 0},
        {"max_error_fraction", 0.05},
        {"passed", false},
        {"reason", "2 error findings > max_errors 0"}}},
      {"checks",
       {{{"name", "nonfinite"},
         {"severity", "error"},
         {"description", "NaN or inf in state, action or depth"},
         {"threshold", {{"allow", 0}}},
         {"findings", 2},
         {"episodes", 1},
         {"worst",
          {{{"episode", kEvilId},
            {"ordinal", 3},
            {"step", 4},
            {"value", nullptr},
            {"message", kEvilMessage}}}}},
        {{"name", "static_episode"},
         {"severity", "warning"},
         {"description", "action variance below threshold"},
         {"threshold", 1e-6},
         {"findings", 0},
         {"episodes", 0},
         {"worst", Json::array()}},
        {{"name", "resolution"}, {"severity", "info"}, {"description", "camera sizes"}}}},
      {"quarantine",
       {{"enabled", true},
        {"episodes",
         {{{"episode", kEvilId},
           {"ordinal", 3},
           {"reasons", {"nonfinite: state x is NaN at step 4"}}}}}}},
      {"histograms",
       {{"state", {Dim("x", -1, 1), Dim("y", 0, 0)}},  // y: all-equal edges
        {"action",
         {Dim("a0", 0, 2),
          {{"name", "empty"}, {"edges", Json::array()}, {"counts", Json::array()}}}}}},
      {"diagnostics",
       {{"modality", "state"},
        {"horizon", 4},
        {"rows",
         {{{"policy", "stride 1"}, {"mean_distance", {0.1, 0.2, 0.3, 0.4}}, {"samples", 240}},
          {{"policy", "keyframes"}, {"mean_distance", {0.5, kNaN, 0.7, 0.75}}, {"samples", 40}}}},
        {"pca",
         {{"explained_variance_ratio", {0.6, 0.2}},
          {"points", {{0.0, 1.0}, {1.0, 0.5}, {-1.0, -0.5}, {0.2, 0.1}}},
          {"labels", {"stride", "stride", "keyframes", "keyframes"}}}}}},
      {"episodes",
       {Episode(3, kEvilId, kEvilInstruction, true), Episode(7, "bridge/7", "open drawer", false)}},
  };
  return report;
}

Json MinimalReport() {
  return {{"title", "lastcot validation: tiny"},
          {"dataset", {{"name", "tiny"}, {"episodes", 0}}},
          {"checks", Json::array()}};
}

size_t Count(const std::string& s, const std::string& what) {
  size_t n = 0;
  for (size_t p = s.find(what); p != std::string::npos; p = s.find(what, p + what.size())) ++n;
  return n;
}

std::string Lower(std::string s) {
  for (char& c : s) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return s;
}

// Every <svg ...>...</svg> block, in order.
std::vector<std::string> SvgBlocks(const std::string& html) {
  std::vector<std::string> out;
  for (size_t p = html.find("<svg"); p != std::string::npos; p = html.find("<svg", p + 1)) {
    const size_t e = html.find("</svg>", p);
    if (e == std::string::npos) break;
    out.push_back(html.substr(p, e + 6 - p));
  }
  return out;
}

// Attribute values (between double quotes inside tags) of an SVG block: where coordinates live.
std::vector<std::string> AttributeValues(const std::string& svg) {
  std::vector<std::string> out;
  bool in_tag = false;
  for (size_t i = 0; i < svg.size(); ++i) {
    if (svg[i] == '<') in_tag = true;
    if (svg[i] == '>') in_tag = false;
    if (in_tag && svg[i] == '"') {
      const size_t e = svg.find('"', i + 1);
      if (e == std::string::npos) break;
      out.push_back(svg.substr(i + 1, e - i - 1));
      i = e;
    }
  }
  return out;
}

void ExpectValidSvg(const std::string& html) {
  EXPECT_EQ(Count(html, "<svg"), Count(html, "</svg>"));
  for (const std::string& svg : SvgBlocks(html)) {
    EXPECT_EQ(Count(svg, "<svg"), 1u) << "nested or unclosed svg";
    for (const std::string& v : AttributeValues(svg)) {
      const std::string l = Lower(v);
      EXPECT_EQ(l.find("nan"), std::string::npos) << "attribute value '" << v << "' in " << svg;
      EXPECT_EQ(l.find("inf"), std::string::npos) << "attribute value '" << v << "' in " << svg;
    }
  }
}

TEST(ReportHtml, RichReportHasEverySectionInOrder) {
  const std::string html = RenderReportHtml(RichReport());
  ASSERT_EQ(html.rfind("<!DOCTYPE html>", 0), 0u);
  EXPECT_NE(html.find("</html>"), std::string::npos);
  std::vector<std::string> in_order = {"<h1>lastcot validation: bridge</h1>",
                                       "id=\"gate\"",
                                       "id=\"checks\"",
                                       "id=\"quarantine\"",
                                       "id=\"dataset\"",
                                       "id=\"histograms\"",
                                       "id=\"diagnostics\"",
                                       "id=\"episodes\"",
                                       "<section class=\"episode\" id=\"ep-3\"",
                                       "<section class=\"episode\" id=\"ep-7\""};
  size_t pos = 0;
  for (const std::string& s : in_order) {
    const size_t p = html.find(s, pos);
    ASSERT_NE(p, std::string::npos) << s << " missing or out of order";
    pos = p;
  }
  EXPECT_NE(html.find("FAILED"), std::string::npos);
  EXPECT_NE(html.find("2 error findings &gt; max_errors 0"), std::string::npos);
  for (const char* s : {"nonfinite", "static_episode", "resolution", "sev-error", "sev-warning",
                        "sev-info", "open drawer", "5 Hz", "primary, secondary", "PC1 0.6",
                        "stride 1", "keyframes", "q01", "q99", "gripper_open"}) {
    EXPECT_NE(html.find(s), std::string::npos) << s;
  }
  // Links to episode sections from the worst findings, quarantine and episode index.
  EXPECT_GE(Count(html, "href=\"#ep-3\""), 3u);
  EXPECT_GE(Count(html, "href=\"#ep-7\""), 1u);
  // Histograms: 4 dims; traces: 3 dims x 2 episodes; 2 gripper; 1 distance plot; 1 PCA; 2 clouds.
  EXPECT_EQ(Count(html, "<svg"), 4u + 6u + 2u + 1u + 1u + 2u);
  // The data: thumbnail is embedded, the https one is not.
  EXPECT_EQ(Count(html, "<img class=\"thumb\""), 2u);  // one per episode
  EXPECT_NE(html.find("src=\"data:image/png;base64,"), std::string::npos);
  EXPECT_NE(html.find("step 3 &middot; primary"), std::string::npos);
}

// A check entry of the report JSON with `findings` findings in `episodes` episodes, the first
// listed one in episode `ordinal`.
Json CheckJson(const std::string& name, const std::string& severity, int findings, int episodes,
               int ordinal = 3) {
  Json worst = Json::array();
  if (findings > 0) {
    worst.push_back({{"episode", "bridge/" + std::to_string(ordinal)},
                     {"ordinal", ordinal},
                     {"step", 2},
                     {"value", 1.5},
                     {"message", name + " message"}});
  }
  return {{"name", name},
          {"severity", severity},
          {"enabled", true},
          {"description", name + " description"},
          {"threshold", Json::object()},
          {"findings", findings},
          {"episodes", episodes},
          {"worst", worst}};
}

// The position of `what` in `html` (npos fails the test with `what` named).
size_t At(const std::string& html, const std::string& what, size_t from = 0) {
  const size_t p = html.find(what, from);
  EXPECT_NE(p, std::string::npos) << what;
  return p;
}

// What a reader came for comes first: the checks with findings, worst first (errors, then
// episodes affected, then findings), the checks without findings in one collapsed line, the
// episode sections last.
TEST(ReportHtml, FindingsComeFirstWorstFirstAndCleanChecksCollapse) {
  Json report = RichReport();
  Json checks = Json::array();
  checks.push_back(CheckJson("clean_a", "error", 0, 0));
  checks.push_back(CheckJson("warn_few", "warning", 9, 2));
  checks.push_back(CheckJson("info_many", "info", 40, 20));
  checks.push_back(CheckJson("clean_b", "warning", 0, 0));
  checks.push_back(CheckJson("warn_many", "warning", 3, 3));
  checks.push_back(CheckJson("err_one", "error", 1, 1));
  checks.push_back(CheckJson("warn_tie", "warning", 5, 2));  // ties warn_few on episodes
  Json off = CheckJson("off_c", "warning", 0, 0);
  off["enabled"] = false;
  checks.push_back(off);
  checks.push_back(CheckJson("clean_d", "info", 0, 0));
  report["checks"] = checks;
  const std::string html = RenderReportHtml(report);

  // Summary table rows in this order, all before the collapsed line, the per-check details and
  // the episode sections.
  const size_t table = At(html, "<table class=\"findings\">");
  size_t pos = table;
  for (const char* name : {"err_one", "warn_many", "warn_few", "warn_tie", "info_many"}) {
    const size_t p = At(html, "<tr><td><a href=\"#check-" + std::string(name) + "\">", pos);
    ASSERT_NE(p, std::string::npos);
    pos = p;
  }
  const size_t table_end = At(html, "</table>", table);
  EXPECT_GT(table_end, pos);
  // The first listed finding, linked to its episode section, is in the row.
  EXPECT_NE(html.substr(table, table_end - table)
                .find("<a href=\"#ep-3\">bridge/3</a>, step 2: "
                      "err_one message"),
            std::string::npos);
  // The clean checks and the disabled one: named in one <summary> line, after the table.
  const size_t clean = At(html, "<details class=\"clean\"");
  EXPECT_GT(clean, table_end);
  const size_t summary_end = At(html, "</summary>", clean);
  const std::string line = html.substr(clean, summary_end - clean);
  EXPECT_EQ(line.find("<br"), std::string::npos);
  EXPECT_NE(line.find("<b>3 checks without findings</b>: clean_a, clean_b, clean_d"),
            std::string::npos)
      << line;
  EXPECT_NE(line.find("<b>1 check disabled</b>: off_c"), std::string::npos) << line;
  for (const char* name : {"err_one", "warn_many", "warn_few", "info_many"}) {
    EXPECT_EQ(line.find(name), std::string::npos) << name;
  }
  EXPECT_EQ(Count(html, "<details class=\"clean\""), 1u);
  // Only the checks with findings get a section of their own, in the same order, after the line.
  EXPECT_EQ(Count(html, "<section class=\"check\""), 5u);
  pos = summary_end;
  for (const char* name : {"err_one", "warn_many", "warn_few", "warn_tie", "info_many"}) {
    const size_t p =
        At(html, "<section class=\"check\" id=\"check-" + std::string(name) + "\">", pos);
    ASSERT_NE(p, std::string::npos);
    pos = p;
  }
  for (const char* name : {"clean_a", "clean_b", "off_c", "clean_d"}) {
    EXPECT_EQ(html.find("id=\"check-" + std::string(name) + "\""), std::string::npos) << name;
  }
  // The gate and its counts above the findings; every episode section below them.
  EXPECT_LT(At(html, "FAILED"), table);
  EXPECT_LT(At(html, "episodes with errors"), table);
  EXPECT_GT(At(html, "<section class=\"episode\""), pos);
  EXPECT_GT(At(html, "id=\"histograms\""), pos);
}

TEST(ReportHtml, NoFindingsSaysSoInOneLine) {
  Json report = RichReport();
  Json checks = Json::array();
  for (const char* name : {"a", "b", "c"}) checks.push_back(CheckJson(name, "warning", 0, 0));
  report["checks"] = checks;
  const std::string html = RenderReportHtml(report);
  EXPECT_NE(html.find("<p>No check has a finding.</p>"), std::string::npos);
  EXPECT_EQ(html.find("<table class=\"findings\">"), std::string::npos);
  EXPECT_NE(html.find("<summary><b>3 checks without findings</b>: a, b, c</summary>"),
            std::string::npos);
  EXPECT_EQ(Count(html, "<section class=\"check\""), 0u);
}

// Episode sections are headed by the id (the ordinal shifts when an earlier episode failed to
// ingest), and a finding links only to sections the page has.
TEST(ReportHtml, EpisodesAreNamedByIdAndLinkedOnlyWhenShown) {
  Json report = RichReport();
  report["checks"].push_back(CheckJson("elsewhere", "warning", 1, 1, /*ordinal=*/99));
  report["checks"].push_back(CheckJson("unreadable", "error", 1, 1, /*ordinal=*/-1));
  const std::string html = RenderReportHtml(report);
  EXPECT_NE(html.find("<section class=\"episode\" id=\"ep-7\"><h3>bridge/7</h3>"),
            std::string::npos);
  EXPECT_NE(html.find("ordinal 7 &middot; steps: 10"), std::string::npos);
  EXPECT_EQ(html.find("href=\"#ep-99\""), std::string::npos);
  EXPECT_EQ(html.find("href=\"#ep--1\""), std::string::npos);
  EXPECT_NE(html.find("<td class=\"msg\">bridge/99, step 2: elsewhere message"), std::string::npos);
  // Every in-page link has its target.
  for (size_t p = html.find("href=\"#"); p != std::string::npos; p = html.find("href=\"#", p + 1)) {
    const size_t e = html.find('"', p + 7);
    const std::string target = html.substr(p + 7, e - p - 7);
    EXPECT_NE(html.find("id=\"" + target + "\""), std::string::npos) << target;
  }
}

TEST(ReportHtml, EscapesAllTextFromTheData) {
  const std::string html = RenderReportHtml(RichReport());
  EXPECT_EQ(html.find("<script"), std::string::npos);
  EXPECT_EQ(html.find("<b>carrot"), std::string::npos);
  EXPECT_NE(html.find("bridge/&lt;script&gt;alert(1)&lt;/script&gt;&amp;co/3"), std::string::npos);
  EXPECT_NE(html.find("put &lt;b&gt;carrot&lt;/b&gt; &amp; &quot;plate&quot; &lt;script&gt;x()"),
            std::string::npos);
  EXPECT_NE(html.find("state x is NaN &lt;script&gt;y()&lt;/script&gt;"), std::string::npos);
}

TEST(ReportHtml, HasNoNetworkReferences) {
  const std::string html = Lower(RenderReportHtml(RichReport()));
  EXPECT_EQ(html.find("http://"), std::string::npos);
  EXPECT_EQ(html.find("https://"), std::string::npos);
  EXPECT_EQ(html.find("url("), std::string::npos);
  EXPECT_EQ(html.find("<link"), std::string::npos);
  EXPECT_EQ(html.find("<script"), std::string::npos);
  EXPECT_EQ(html.find("@import"), std::string::npos);
  // The URL in a message is still shown, just not as a "://" substring.
  EXPECT_NE(html.find("see http&#58;//example.com"), std::string::npos);
}

TEST(ReportHtml, SvgIsBalancedAndCoordinatesAreFinite) {
  ExpectValidSvg(RenderReportHtml(RichReport()));
}

TEST(ReportHtml, IsDeterministic) {
  const Json report = RichReport();
  EXPECT_EQ(RenderReportHtml(report), RenderReportHtml(report));
  const Json reparsed = Json::parse(report.dump());  // NaN became null: a different report
  EXPECT_EQ(RenderReportHtml(reparsed), RenderReportHtml(reparsed));
}

TEST(ReportHtml, MinimalReportRenders) {
  const std::string html = RenderReportHtml(MinimalReport());
  EXPECT_NE(html.find("<h1>lastcot validation: tiny</h1>"), std::string::npos);
  EXPECT_NE(html.find("no gate result"), std::string::npos);
  for (const char* id :
       {"dataset", "gate", "checks", "quarantine", "histograms", "diagnostics", "episodes"}) {
    EXPECT_NE(html.find("id=\"" + std::string(id) + "\""), std::string::npos) << id;
  }
  EXPECT_EQ(Count(html, "<svg"), 0u);
  EXPECT_NE(html.find("</html>"), std::string::npos);
  // Not even an object: still a page.
  EXPECT_NE(RenderReportHtml(Json()).find("</html>"), std::string::npos);
  EXPECT_NE(RenderReportHtml(Json::array({1, 2})).find("</html>"), std::string::npos);
}

TEST(ReportHtml, DegenerateDataGivesValidSvg) {
  Json ep = {
      {"id", "e"},
      {"ordinal", 0},
      {"traces",
       {{"steps", Json::array()},
        {"state",
         {{"names", {"empty", "nan", "one", "inf", "huge"}},
          {"values",
           {Json::array(), {kNaN, kNaN}, {2.0}, {kInf, -kInf, 1.0}, {1e308, -1e308, 1e308}}}}},
        {"action", {{"names", Json::array()}, {"values", {{1, 1, 1, 1}}}}},
        {"gripper_open", nullptr}}},
      {"keyframes", {kNaN, 1}},
      {"clouds",
       {{{"step", 0}, {"points", Json::array()}},
        {{"step", 1}, {"points", {{1, 1}}}},
        {{"step", 2}, {"points", {{"a", "b"}, {kNaN, 0}, 3}}}}}};
  Json report = {{"title", "degenerate"},
                 {"histograms",
                  {{"state",
                    {{{"name", "all-equal"},
                      {"edges", {1, 1, 1}},
                      {"counts", {0, 0}},
                      {"q01", kNaN},
                      {"q99", kInf}},
                     {{"name", "mismatched"}, {"edges", {0, 1}}, {"counts", {5, 6, 7}}},
                     {{"name", "missing"}}}}}},
                 {"diagnostics",
                  {{"horizon", 3},
                   {"rows", {{{"policy", "p"}, {"mean_distance", Json::array()}}}},
                   {"pca", {{"points", {{kNaN, kNaN}}}}}}},
                 {"episodes", {ep}}};
  const std::string html = RenderReportHtml(report);
  ExpectValidSvg(html);
  EXPECT_GT(Count(html, "<svg"), 8u);
  EXPECT_NE(html.find("no finite data"), std::string::npos);
}

// ---- browser test: Debian's chromium, headless -----------------------------------------------

constexpr const char* kChromium = "/usr/bin/chromium";

struct BrowserRun {
  int exit_code = -1;
  std::vector<std::string> console_lines;  // lines chromium logged for console messages
  std::string log;
};

// Loads `html_path` in headless chromium, takes a 1280x2000 screenshot into `png_path`.
// With --enable-logging=stderr, every console message of the page (console.log/warn/error and
// uncaught exceptions alike; chromium 156 logs them all at INFO) is one stderr line such as
//   [123:123:1213/115249.331487:INFO:CONSOLE:1] "x", source: file:///tmp/err.html (1)
// (older versions wrote "CONSOLE(1)"), so ":CONSOLE" identifies them.
BrowserRun RunChromium(const fs::path& dir, const fs::path& html_path, const fs::path& png_path) {
  const fs::path log_path = dir / (html_path.stem().string() + ".log");
  const std::string cmd = std::string("timeout 120 ") + kChromium +
                          " --headless --no-sandbox --disable-gpu --hide-scrollbars"
                          " --window-size=1280,2000 --enable-logging=stderr --v=0"
                          " --no-first-run --user-data-dir=" +
                          (dir / "profile").string() + " --screenshot=" + png_path.string() +
                          " file://" + html_path.string() + " >" + log_path.string() + " 2>&1";
  BrowserRun run;
  run.exit_code = std::system(cmd.c_str());
  std::ifstream in(log_path);
  std::string line;
  while (std::getline(in, line)) {
    run.log += line + "\n";
    if (line.find(":CONSOLE") != std::string::npos) run.console_lines.push_back(line);
  }
  return run;
}

void WriteFile(const fs::path& p, const std::string& text) {
  std::ofstream out(p, std::ios::binary);
  out << text;
}

TEST(ReportHtml, BrowserRendersWithoutConsoleErrors) {
  if (!fs::exists(kChromium)) GTEST_SKIP() << "chromium not installed (tools/setup.sh installs it)";
  const fs::path dir =
      fs::temp_directory_path() / ("lastcot_report_html_test_" + std::to_string(::getpid()));
  fs::remove_all(dir);
  fs::create_directories(dir);

  // The detector itself: a page that logs an error and throws must be caught.
  WriteFile(dir / "control.html",
            "<!DOCTYPE html><html><body><p>control</p><script>console.error(\"x\");"
            "throw new Error(\"boom\");</script></body></html>");
  const BrowserRun control = RunChromium(dir, dir / "control.html", dir / "control.png");
  ASSERT_EQ(control.exit_code, 0) << control.log;
  ASSERT_EQ(control.console_lines.size(), 2u) << control.log;
  EXPECT_NE(control.console_lines[0].find("\"x\""), std::string::npos) << control.log;
  EXPECT_NE(control.console_lines[1].find("Uncaught Error: boom"), std::string::npos)
      << control.log;

  // The report has no script at all, so any console line (an error, a blocked resource) is a bug.
  WriteFile(dir / "report.html", RenderReportHtml(RichReport()));
  const BrowserRun run = RunChromium(dir, dir / "report.html", dir / "shot.png");
  ASSERT_EQ(run.exit_code, 0) << run.log;
  EXPECT_TRUE(run.console_lines.empty()) << run.log;

  ASSERT_TRUE(fs::exists(dir / "shot.png")) << run.log;
  const cv::Mat shot = cv::imread((dir / "shot.png").string(), cv::IMREAD_COLOR);
  ASSERT_FALSE(shot.empty());
  EXPECT_EQ(shot.cols, 1280);
  cv::Scalar mean, stddev;
  cv::meanStdDev(shot, mean, stddev);
  EXPECT_GT(stddev[0] + stddev[1] + stddev[2], 30.0) << "screenshot looks blank";
  // Coloured pixels exist (the red FAILED banner, blue histogram bars): not a grey-only page.
  cv::Mat channels[3];
  cv::split(shot, channels);
  cv::Mat diff;
  cv::absdiff(channels[2], channels[0], diff);  // |R - B|
  EXPECT_GT(cv::countNonZero(diff > 60), 1000);
  fs::remove_all(dir);
}

}  // namespace
}  // namespace lastcot
