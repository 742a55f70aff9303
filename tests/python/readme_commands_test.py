#!/usr/bin/python3
"""Every shell command README.md shows works as written (issue 15).

Extracts the commands of README.md's fenced ```sh blocks (a line ending in a backslash goes on
on the next line), and runs them in order with bash, in a fresh copy of the repository's
layout: a scratch folder whose top-level entries link to the repository's (so `ws/...`
workspaces start empty), `build` linking to the build being tested, and `../shared` linking to
the shared data. Each must exit 0.

Commands that cannot run here are listed in NOT_HERE with the test that covers them instead;
the list must name only commands the README has, so it cannot hide a command that changed.
Commands that read ../shared/data are skipped with a message when it is absent.

  readme_commands_test.py REPO BUILD_DIR SHARED_DATA_DIR
"""
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

# Shown in the README, run elsewhere.
NOT_HERE = {
    "tools/setup.sh": ".ci/run runs `tools/setup.sh --test`, which does the same and more",
    "tools/setup.sh --test": ".ci/run runs it (it installs, builds and runs this very test)",
}
TIMEOUT_S = 600  # per command: the RLBench commands with encode take ~30 s on 2 cores


def readme_commands(readme_text):
    """The commands of the ```sh blocks, continuation lines joined, comments dropped."""
    commands = []
    for block in re.findall(r"^```sh\n(.*?)^```", readme_text, flags=re.S | re.M):
        pending = ""
        for line in block.splitlines():
            stripped = line.strip()
            if not pending and (not stripped or stripped.startswith("#")):
                continue
            if stripped.endswith("\\"):
                pending += stripped[:-1].rstrip() + " "
                continue
            commands.append((pending + stripped).strip())
            pending = ""
        if pending:
            raise SystemExit("FAIL: a README command ends in a backslash: " + pending)
    return commands


def scratch_layout(repo, build_dir, shared, root):
    """root/repo mirrors the repository (links) with `build` -> build_dir, root/shared -> shared."""
    work = os.path.join(root, "repo")
    os.makedirs(work)
    for name in sorted(os.listdir(repo)):
        if name in ("build", "ws", "workspace", ".git"):
            continue
        os.symlink(os.path.join(repo, name), os.path.join(work, name))
    os.symlink(os.path.abspath(build_dir), os.path.join(work, "build"))
    if os.path.isdir(shared):
        os.symlink(os.path.abspath(os.path.join(shared, "..")),
                   os.path.join(root, "shared"))
    return work


def main():
    if len(sys.argv) != 4:
        raise SystemExit(__doc__)
    repo, build_dir, shared = (os.path.abspath(p) for p in sys.argv[1:4])
    with open(os.path.join(repo, "README.md"), encoding="utf-8") as f:
        commands = readme_commands(f.read())
    if len(commands) < 3:
        raise SystemExit("FAIL: found only %d commands in README.md's ```sh blocks" % len(commands))
    stale = [c for c in NOT_HERE if c not in commands]
    if stale:
        raise SystemExit("FAIL: NOT_HERE lists commands the README no longer shows: %s" % stale)

    passed = failed = skipped = 0
    root = tempfile.mkdtemp(prefix="lastcot_readme_")
    try:
        work = scratch_layout(repo, build_dir, shared, root)
        for cmd in commands:
            if cmd in NOT_HERE:
                print("not here: %s  (%s)" % (cmd, NOT_HERE[cmd]))
                skipped += 1
                continue
            if "../shared/" in cmd and not os.path.isdir(shared):
                print("SKIP (no shared data at %s): %s" % (shared, cmd))
                skipped += 1
                continue
            t0 = time.monotonic()
            r = subprocess.run(["bash", "-c", cmd], cwd=work, stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, timeout=TIMEOUT_S, text=True)
            dt = time.monotonic() - t0
            if r.returncode == 0:
                print("ok (%.1f s): %s" % (dt, cmd))
                passed += 1
            else:
                print("FAILED (exit %d, %.1f s): %s\n%s" % (r.returncode, dt, cmd,
                                                           r.stdout[-4000:]))
                failed += 1
    finally:
        shutil.rmtree(root, ignore_errors=True)
    print("%d passed, %d failed, %d skipped" % (passed, failed, skipped))
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
