#!/usr/bin/python3
"""The user documentation's links resolve (README.md and docs/*.md).

Usage: docs_links_test.py [REPO_ROOT]   (default: the repository this file is in)

For every relative markdown link `[text](path)` or `[text](path#anchor)` (and `[text](#anchor)`)
outside code spans and fenced code blocks:
  - the path, taken relative to the page, must exist inside the repository;
  - an anchor must be the GitHub slug of a heading of the target page (a .md file).
Every docs/*.md page must be linked from README.md.
Links with a scheme (https:, mailto:) are not followed: nothing here needs the network.

GitHub's slug rule (github-slugger, what github.com renders): lowercase, remove every character
that is not a letter, digit, space, '-' or '_', turn each space into '-'; a repeated slug gets
-1, -2, ... appended. Markdown inside the heading is reduced to its text first (backticks,
emphasis markers and link targets dropped).
Exit status 0 when everything resolves, 1 with one line per broken link otherwise.
"""
import os
import re
import sys
import unicodedata

FENCE = re.compile(r"^\s{0,3}(```|~~~)")
HEADING = re.compile(r"^\s{0,3}(#{1,6})\s+(.*?)\s*#*\s*$")
# [text](target) or [text](target "title"); the text may hold one level of nested brackets.
LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\[\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
CODE_SPAN = re.compile(r"(`+)(?:(?!\1).)+?\1")
SCHEME = re.compile(r"^[a-zA-Z][a-zA-Z0-9+.-]*:")


def strip_inline_markdown(text):
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", text)  # links -> their text
    text = text.replace("`", "")
    text = re.sub(r"(\*\*|__|\*|_)(?=\S)(.+?)(?<=\S)\1", r"\2", text)  # emphasis markers
    return text


def slug(heading_text):
    text = strip_inline_markdown(heading_text).strip().lower()
    out = []
    for ch in text:
        cat = unicodedata.category(ch)
        if ch in "-_ " or cat[0] in ("L", "N") or cat == "Mn":
            out.append("-" if ch == " " else ch)
    return "".join(out)


def page_lines(path):
    """Lines outside fenced code blocks, with their numbers."""
    in_fence = None
    with open(path, encoding="utf-8") as f:
        for number, line in enumerate(f, 1):
            m = FENCE.match(line)
            if m:
                if in_fence is None:
                    in_fence = m.group(1)
                elif m.group(1) == in_fence:
                    in_fence = None
                continue
            if in_fence is None:
                yield number, line.rstrip("\n")


def anchors_of(path, cache={}):
    if path not in cache:
        seen = {}
        anchors = set()
        for _, line in page_lines(path):
            m = HEADING.match(line)
            if not m:
                continue
            base = slug(m.group(2))
            n = seen.get(base, 0)
            seen[base] = n + 1
            anchors.add(base if n == 0 else "%s-%d" % (base, n))
        # Explicit HTML anchors count as well.
        with open(path, encoding="utf-8") as f:
            anchors.update(re.findall(r"<a\s+(?:name|id)=\"([^\"]+)\"", f.read()))
        cache[path] = anchors
    return cache[path]


def links_of(path):
    for number, line in page_lines(path):
        for m in LINK.finditer(CODE_SPAN.sub("", line)):
            yield number, m.group(1)


def check(root):
    root = os.path.realpath(root)
    docs_dir = os.path.join(root, "docs")
    readme = os.path.join(root, "README.md")
    pages = [readme]
    if os.path.isdir(docs_dir):
        pages += sorted(os.path.join(docs_dir, f) for f in os.listdir(docs_dir) if f.endswith(".md"))
    errors = []
    linked_from_readme = set()
    n_links = 0
    for page in pages:
        if not os.path.isfile(page):
            errors.append("%s: missing" % os.path.relpath(page, root))
            continue
        rel_page = os.path.relpath(page, root)
        for number, target in links_of(page):
            if SCHEME.match(target):
                continue
            n_links += 1
            where = "%s:%d: [..](%s)" % (rel_page, number, target)
            path_part, _, anchor = target.partition("#")
            if path_part:
                dest = os.path.realpath(os.path.join(os.path.dirname(page), path_part))
            else:
                dest = page
            if not (dest == root or dest.startswith(root + os.sep)):
                errors.append("%s: points outside the repository" % where)
                continue
            if not os.path.exists(dest):
                errors.append("%s: %s does not exist" % (where, os.path.relpath(dest, root)))
                continue
            if page == readme:
                linked_from_readme.add(dest)
            if anchor:
                if not dest.endswith(".md") or not os.path.isfile(dest):
                    errors.append("%s: an anchor on a file that is not a markdown page" % where)
                elif anchor not in anchors_of(dest):
                    errors.append("%s: no heading of %s has the slug '%s'"
                                  % (where, os.path.relpath(dest, root), anchor))
    for page in pages[1:]:
        if page not in linked_from_readme:
            errors.append("README.md: does not link %s" % os.path.relpath(page, root))
    return errors, len(pages), n_links


def self_test():
    """The slug rule on headings of the kinds these pages use (GitHub's rendering)."""
    cases = {
        "Set up (fresh Debian 12)": "set-up-fresh-debian-12",
        "Output schema (`DIR/assemble/`)": "output-schema-dirassemble",
        "Training with mixed fast:slow ratios (1:1, 1:2, 1:4)":
            "training-with-mixed-fastslow-ratios-11-12-14",
        "Forward kinematics (`formats/urdf/`)": "forward-kinematics-formatsurdf",
        "Keyframes, statistics and tokens: conventions matched":
            "keyframes-statistics-and-tokens-conventions-matched",
        "The **LaST0** export": "the-last0-export",
        "crash_safety and re-runs": "crash_safety-and-re-runs",
    }
    bad = ["slug(%r) = %r, expected %r" % (h, slug(h), s) for h, s in cases.items() if slug(h) != s]
    return bad


def main():
    root = sys.argv[1] if len(sys.argv) > 1 else os.path.join(os.path.dirname(__file__), "..", "..")
    errors = self_test()
    more, n_pages, n_links = check(root)
    errors += more
    for e in errors:
        print("FAIL:", e)
    if errors:
        print("docs_links: %d problem(s)" % len(errors))
        return 1
    print("docs_links: %d pages, %d relative links, all resolve" % (n_pages, n_links))
    return 0


if __name__ == "__main__":
    sys.exit(main())
