#!/usr/bin/python3
"""The source tree's layering, checked on the files themselves (issue 15).

Usage: layering_test.py SOURCE_DIR

  pipeline/  the core: includes nothing from formats/, stages/ or tools/ (nor a header generated
             from their .proto files), and pipeline/CMakeLists.txt links no library that
             formats/ or stages/ define and names none of their folders;
  formats/   readers and writers: include nothing from stages/ or tools/;
  stages/X/  includes no other stage's headers (stages meet only through workspace files,
             pipeline/stage.h).

A violation is printed as FILE:LINE: the offending line. Stdlib only: it runs wherever ctest does.
"""
import os
import re
import sys

SOURCE_EXT = (".h", ".hpp", ".cc", ".cpp", ".proto")
INCLUDE_RE = re.compile(r'^\s*#\s*include\s*["<]([^">]+)[">]|^\s*import\s+(?:public\s+)?"([^"]+)"')
FAILURES = []


def sources(root):
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames.sort()
        for name in sorted(filenames):
            if name.endswith(SOURCE_EXT):
                yield os.path.join(dirpath, name)


def includes(path):
    with open(path, encoding="utf-8", errors="replace") as f:
        for number, line in enumerate(f, 1):
            m = INCLUDE_RE.match(line)
            if m:
                yield number, (m.group(1) or m.group(2)), line.rstrip("\n")


def fail(src, path, number, line, why):
    FAILURES.append("%s:%d: %s  (%s)" % (os.path.relpath(path, src), number, line.strip(), why))


def generated_headers(src, top):
    """The .pb.h names the .proto files under top/ generate (included without a folder)."""
    names = set()
    for path in sources(os.path.join(src, top)):
        if path.endswith(".proto"):
            names.add(os.path.basename(path)[: -len(".proto")] + ".pb.h")
    return names


def defined_libraries(src, top):
    """Library targets that top/**/CMakeLists.txt define with add_library."""
    names = set()
    for dirpath, _, filenames in os.walk(os.path.join(src, top)):
        if "CMakeLists.txt" in filenames:
            with open(os.path.join(dirpath, "CMakeLists.txt"), encoding="utf-8") as f:
                names.update(re.findall(r"add_library\s*\(\s*([A-Za-z0-9_.+-]+)", f.read()))
    return names


def check_includes(src, top, forbidden_prefixes, forbidden_headers, why):
    for path in sources(os.path.join(src, top)):
        for number, inc, line in includes(path):
            if inc.startswith(forbidden_prefixes) or ("/" not in inc and inc in forbidden_headers):
                fail(src, path, number, line, why)


def check_pipeline_cmake(src):
    path = os.path.join(src, "pipeline", "CMakeLists.txt")
    libs = defined_libraries(src, "formats") | defined_libraries(src, "stages")
    with open(path, encoding="utf-8") as f:
        for number, line in enumerate(f, 1):
            code = line.split("#", 1)[0]
            words = set(re.findall(r"[A-Za-z0-9_./${}+-]+", code))
            for w in sorted(words):
                if w in libs:
                    fail(src, path, number, line, "pipeline links %s, a library of formats/ or stages/" % w)
                elif re.search(r"(^|/)(formats|stages)(/|$)", w):
                    fail(src, path, number, line, "pipeline names a formats/ or stages/ folder")


def main():
    if len(sys.argv) != 2:
        print(__doc__)
        return 2
    src = os.path.abspath(sys.argv[1])
    for top in ("pipeline", "formats", "stages"):
        if not os.path.isdir(os.path.join(src, top)):
            print("FAIL: %s has no %s/ folder" % (src, top))
            return 1
    outer_pb = generated_headers(src, "formats") | generated_headers(src, "stages")
    check_includes(src, "pipeline", ("formats/", "stages/", "tools/"), outer_pb,
                   "pipeline/ is the core: it includes nothing from formats/, stages/ or tools/")
    check_includes(src, "formats", ("stages/", "tools/"), generated_headers(src, "stages"),
                   "formats/ includes nothing from stages/ or tools/")
    for stage in sorted(os.listdir(os.path.join(src, "stages"))):
        if not os.path.isdir(os.path.join(src, "stages", stage)):
            continue
        for path in sources(os.path.join(src, "stages", stage)):
            for number, inc, line in includes(path):
                if inc.startswith(("stages/", "tools/")) and not inc.startswith("stages/%s/" % stage):
                    fail(src, path, number, line,
                         "a stage includes no other stage's headers (nor tools/)")
    check_pipeline_cmake(src)
    for f in FAILURES:
        print("FAIL:", f)
    if FAILURES:
        print("%d layering violation(s)" % len(FAILURES))
        return 1
    print("layering ok: pipeline/ -> (nothing), formats/ -> pipeline/, stages/<s>/ -> pipeline/, "
          "formats/, stages/<s>/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
