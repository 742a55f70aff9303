#!/usr/bin/python3
"""Crash-safe resume, full disk and read-only output, end to end through lastcot-run.

1. Kill and resume: converts a replicated Bridge RLDS sample (generated here, in a temporary
   folder) once without interruption into a reference workspace, then, many times, starts the same
   conversion in a fresh workspace, SIGKILLs its process group after a seeded random delay spread
   over the run (so kills land in startup, in every stage and between stages; about a third are
   aimed at one stage, from the moment its folder appears, so that the short stages are hit
   mid-stage too), and re-runs the same command until it completes (the re-runs are killed too,
   2 to 4 kills a trial). After each trial:
   - every file of the workspace is byte-identical to the reference's and no other file is there
     (no exclusions: lastcot's outputs hold no times, pids or workspace paths, so even the logs
     that are files, validate/report.*, must match; the console log goes to a file outside);
   - no temporary ("*.tmp.<pid>", "*.tmp", "manifest.json.old") is left anywhere;
   - no completed work is redone: a stage whose manifest existed before a (re-)run keeps its
     manifest's inode and mtime, the re-run logs nothing but "<stage>: up to date" for it, and the
     re-run that completes says so for each of them;
   - after each kill, every manifest present is byte-identical to the reference's (never partial).
   It prints the seed and where the kills landed (first stage without a manifest at kill time; "mid"
   when that stage had written into its folder, "between" when it had not yet, "startup" when the
   process had not logged anything yet).
2. Full disk: a small tmpfs as the workspace; ingest runs while it has room, then the tmpfs is
   filled up to a few sizes of free space and the whole recipe runs: it must exit non-zero with an
   error naming a file of the workspace and "No space left on device", leave no temporaries,
   no manifest that does not match its outputs, and ingest's outputs untouched; once room is made,
   re-running completes to the reference's bytes.
3. Read-only output: a completed workspace on a tmpfs remounted read-only: re-running with
   --force (and one stage alone with --force) exits non-zero with an error naming the file and
   "Read-only file system", and every file stays byte-identical (same inode and mtime); re-running
   without --force finds everything up to date and exits 0.
Parts 2 and 3 need mount(2) (root / CAP_SYS_ADMIN); without it they print "SKIP: ..." and pass.

Usage: crash_resume_test.py LASTCOT_RUN REPO_DIR
Environment: LASTCOT_CRASH_SEED (default: random, printed), LASTCOT_CRASH_KILLS (default 30),
LASTCOT_CRASH_EPISODES (default 500), LASTCOT_CRASH_BUDGET_S (stop adding kill trials after this
many seconds of part 1, default 120).
"""
import collections
import hashlib
import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time

STAGES = ["ingest", "keyframes", "validate", "tokenize", "assemble"]
# validate runs only for recipes with a validate: section; the --set adds one (its gate passes
# on Bridge). Small shards so that ingest, tokenize and assemble commit several files mid-stage.
SETS = ["--set", "validate.gate.max_errors=0",
        "--set", "ingest.episodes_per_shard=64",
        "--set", "assemble.shard_max_samples=500",
        "--threads", "2"]
RUN_TIMEOUT_S = 300
failures = []


def fail(msg):
    failures.append(msg)
    print("FAIL: " + msg, flush=True)


def tree(root):
    """relative path -> (bytes, sha256) of every file under root (dot files included)."""
    out = {}
    for d, _, files in os.walk(root):
        for f in files:
            p = os.path.join(d, f)
            h = hashlib.sha256()
            with open(p, "rb") as fh:
                for chunk in iter(lambda: fh.read(1 << 20), b""):
                    h.update(chunk)
            out[os.path.relpath(p, root)] = (os.path.getsize(p), h.hexdigest())
    return out


def stats(root):
    """relative path -> (inode, mtime_ns, bytes) of every file under root."""
    out = {}
    for d, _, files in os.walk(root):
        for f in files:
            st = os.stat(os.path.join(d, f))
            out[os.path.relpath(os.path.join(d, f), root)] = (st.st_ino, st.st_mtime_ns, st.st_size)
    return out


TEMP_RE = re.compile(r"\.tmp(\.\d+)?$|\.tmp\.|\.old$")


def temporaries(root):
    return sorted(os.path.relpath(os.path.join(d, f), root)
                  for d, _, files in os.walk(root) for f in files if TEMP_RE.search(f))


def manifest_ids(ws):
    out = {}
    for s in STAGES:
        p = os.path.join(ws, s, "manifest.json")
        if os.path.exists(p):
            st = os.stat(p)
            out[s] = (st.st_ino, st.st_mtime_ns)
    return out


def dir_listing(d):
    if not os.path.isdir(d):
        return None
    return sorted((e.name, e.stat().st_mtime_ns, e.stat().st_size) for e in os.scandir(d))


def read(path):
    with open(path, "rb") as f:
        return f.read()


def stage_work_lines(log_text, stage):
    """Lines where `stage` reports work (anything but its up-to-date line)."""
    pat = re.compile(r"\] \w+ " + re.escape(stage) + r"( \([^)]*\))?: ")
    return [l for l in log_text.splitlines()
            if pat.search(l) and "up to date, nothing to do" not in l]


def compare_trees(got, want, what):
    ok = True
    extra = sorted(set(got) - set(want))
    missing = sorted(set(want) - set(got))
    differ = sorted(p for p in set(got) & set(want) if got[p] != want[p])
    if extra:
        fail(f"{what}: files not in the reference: {extra[:10]}")
        ok = False
    if missing:
        fail(f"{what}: reference files missing: {missing[:10]}")
        ok = False
    if differ:
        fail(f"{what}: files differ from the reference: {differ[:10]}")
        ok = False
    return ok


# --- part 1: kill and resume --------------------------------------------------------------------
def wait_for_log(p, log, limit):
    """Seconds from now until the run has logged a line (or exited, or `limit` passed)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < limit:
        if p.poll() is not None or os.path.getsize(log) > 0:
            break
        time.sleep(0.002)
    return time.monotonic() - t0


def wait_for_dir(p, d, limit):
    t0 = time.monotonic()
    while time.monotonic() - t0 < limit and p.poll() is None and not os.path.isdir(d):
        time.sleep(0.001)


def stage_seconds(log_text):
    """stage -> seconds, from the "<stage>[ (part)]: done: ... in 0.43s" lines."""
    out = collections.defaultdict(float)
    for m in re.finditer(r"\] info (\w+)(?: \([^)]*\))?: done: .* in ([\d.]+)s", log_text):
        out[m.group(1)] += float(m.group(2))
    return out


def crash_test(lastcot_run, repo, tmp):
    seed = int(os.environ.get("LASTCOT_CRASH_SEED") or random.SystemRandom().randrange(1 << 31))
    want_kills = int(os.environ.get("LASTCOT_CRASH_KILLS", "30"))
    episodes = int(os.environ.get("LASTCOT_CRASH_EPISODES", "500"))
    budget = float(os.environ.get("LASTCOT_CRASH_BUDGET_S", "120"))
    print(f"crash test: seed {seed} (LASTCOT_CRASH_SEED={seed} reproduces the delays), "
          f"{want_kills} kills, {episodes} episodes", flush=True)
    rng = random.Random(seed)
    t_part = time.monotonic()

    src = os.path.join(tmp, "src", "1.0.0")
    subprocess.run([sys.executable, os.path.join(repo, "tools", "bench", "replicate_rlds.py"),
                    os.path.join(repo, "tests", "data", "bridge_debug", "1.0.0"), src,
                    str(episodes), "8"], check=True, stdout=subprocess.DEVNULL)
    ws = os.path.join(tmp, "ws")
    ref = os.path.join(tmp, "ref")
    logs = os.path.join(tmp, "logs")
    os.makedirs(logs)
    cmd = [lastcot_run, os.path.join(repo, "configs", "bridge.yaml"), "--workspace", ws,
           "--input", src] + SETS

    # The reference, in the same path (so that nothing could differ by the path), then moved.
    log = os.path.join(logs, "reference.log")
    t0 = time.monotonic()
    with open(log, "wb") as lf:
        p = subprocess.Popen(cmd, stdout=lf, stderr=subprocess.STDOUT, start_new_session=True)
        startup = wait_for_log(p, log, RUN_TIMEOUT_S)
        rc = p.wait(timeout=RUN_TIMEOUT_S)
    total = time.monotonic() - t0
    if rc != 0:
        fail(f"reference run exited {rc}:\n" + read(log).decode(errors="replace")[-3000:])
        return
    work = max(total - startup, 0.05)
    durations = stage_seconds(read(log).decode(errors="replace"))
    os.rename(ws, ref)
    ref_tree = tree(ref)
    ref_manifests = {s: read(os.path.join(ref, s, "manifest.json")) for s in STAGES}
    print(f"reference: {total:.2f}s ({startup:.2f}s until the first log line, {work:.2f}s of "
          f"stages), {len(ref_tree)} files, {sum(b for b, _ in ref_tree.values()) >> 20} MiB; "
          + ", ".join(f"{s} {durations[s]:.2f}s" for s in STAGES), flush=True)

    landed = collections.Counter()
    kills = natural = trials = runs = 0
    while kills < want_kills:
        if time.monotonic() - t_part > budget:
            print(f"note: part 1 budget of {budget:.0f}s spent; stopping after {kills} kills",
                  flush=True)
            break
        trials += 1
        shutil.rmtree(ws, ignore_errors=True)
        kills_this_trial = rng.choice([2, 3, 4])
        first_seen = {}  # stage -> (inode, mtime_ns) of its manifest when first seen complete
        attempt = 0
        while True:
            attempt += 1
            runs += 1
            if attempt > 12:
                fail(f"trial {trials}: did not complete after 12 runs")
                return
            before = manifest_ids(ws)
            for s, ident in before.items():
                if first_seen.setdefault(s, ident) != ident:
                    fail(f"trial {trials} run {attempt}: {s}/manifest.json was rewritten "
                         f"(inode/mtime changed) after the stage had completed")
                    first_seen[s] = ident
            # Draw every random number each time, so the sequence depends on the seed alone.
            # Most kills at a time spread over the run; some aimed at one stage (from the moment
            # its folder appears, spread over its duration in the reference run), so that short
            # stages (keyframes, tokenize) are hit mid-stage too; a few during startup.
            mode, pick, u = rng.random(), rng.random(), rng.random()
            kill = attempt <= kills_this_trial
            listing = {s: dir_listing(os.path.join(ws, s)) for s in STAGES}
            not_started = [s for s in STAGES if listing[s] is None]
            target = not_started[int(pick * len(not_started))] if not_started else None
            log = os.path.join(logs, f"trial{trials:03d}-run{attempt}.log")
            with open(log, "wb") as lf:
                p = subprocess.Popen(cmd, stdout=lf, stderr=subprocess.STDOUT,
                                     start_new_session=True)
                killed = False
                if kill:
                    if mode < 0.1:
                        time.sleep(u * startup)
                    elif mode < 0.45 and target is not None:
                        wait_for_dir(p, os.path.join(ws, target), RUN_TIMEOUT_S)
                        time.sleep(u * max(durations[target], 0.005) * 1.1)
                    else:
                        # Over what is left to do (a re-run skips the complete stages).
                        left = work * sum(durations[s] for s in STAGES if s not in before) \
                            / max(sum(durations.values()), 1e-3)
                        wait_for_log(p, log, RUN_TIMEOUT_S)
                        time.sleep(u * max(left, 0.05) * 1.05)
                    if p.poll() is None:
                        os.killpg(p.pid, signal.SIGKILL)
                        killed = True
                rc = p.wait(timeout=RUN_TIMEOUT_S)
                if killed and rc == 0:
                    killed = False  # it exited between poll() and killpg()
            text = read(log).decode(errors="replace")
            for s in before:
                work_lines = stage_work_lines(text, s)
                if work_lines:
                    fail(f"trial {trials} run {attempt}: stage {s} was complete before this run "
                         f"but ran again: {work_lines[:3]}")
            if killed:
                if rc != -signal.SIGKILL:
                    fail(f"trial {trials} run {attempt}: killed run exited {rc}")
                kills += 1
                stage = next((s for s in STAGES
                              if not os.path.exists(os.path.join(ws, s, "manifest.json"))), None)
                if stage is None:
                    where = "after assemble (exiting)"
                elif dir_listing(os.path.join(ws, stage)) != listing[stage]:
                    where = f"{stage} (mid)"
                elif not text.strip():
                    where = f"startup (before {stage})"
                else:
                    where = f"{stage} (between: before its first write)"
                landed[where] += 1
                for s in STAGES:
                    m = os.path.join(ws, s, "manifest.json")
                    if os.path.exists(m) and read(m) != ref_manifests[s]:
                        fail(f"trial {trials} run {attempt}: {s}/manifest.json after the kill "
                             f"differs from the reference's (killed {where})")
                continue
            if kill:
                natural += 1  # finished before its kill time
            if rc != 0:
                fail(f"trial {trials} run {attempt}: exited {rc}:\n{text[-3000:]}")
                return
            for s in before:
                if f"{s}: up to date, nothing to do" not in text:
                    fail(f"trial {trials} run {attempt}: completed without saying that {s} "
                         f"(complete before the run) is up to date")
            break
        got = tree(ws)
        tmps = temporaries(ws)
        if tmps:
            fail(f"trial {trials}: temporaries left: {tmps}")
        if not compare_trees(got, ref_tree, f"trial {trials}"):
            keep = os.path.join(tmp, f"failed-trial{trials}")
            os.rename(ws, keep)
            print(f"  (workspace kept as {keep}; logs in {logs})")
        else:
            for s, ident in first_seen.items():
                if manifest_ids(ws).get(s) != ident:
                    fail(f"trial {trials}: {s}/manifest.json was rewritten after it had completed")
    shutil.rmtree(ws, ignore_errors=True)
    print(f"part 1: {kills} kills in {trials} trials ({runs} runs, {natural} runs finished before "
          f"their kill time), {time.monotonic() - t_part:.1f}s; where the kills landed:",
          flush=True)
    order = {s: i for i, s in enumerate(STAGES)}

    def key(w):
        name = w.split(" ")[0]
        return (order.get(name, -1 if name == "startup" else len(STAGES)), w)

    for where in sorted(landed, key=key):
        print(f"  {landed[where]:3d}  {where}")
    if kills < min(10, want_kills):
        fail(f"only {kills} kills (budget too small for this machine?)")


# --- part 1b: kill and resume a sharded conversion -------------------------------------------
SHARDS = 3


def sharded_commands(bindir, repo, ws, src):
    """The conversion as a scheduler runs it: every stage as SHARDS shard tasks, then its reduce.
    (label, stage, manifest that says the command's work is done, argv)"""
    out = []
    for s in STAGES:
        first = [os.path.join(bindir, "lastcot-" + s), "--workspace", ws, "--threads", "2"]
        if s == "ingest":
            first += ["--recipe", os.path.join(repo, "configs", "bridge.yaml"), "--input", src] + \
                [a for a in SETS if a not in ("--threads", "2")]
        for i in range(SHARDS):
            part = f"{i:05d}-of-{SHARDS:05d}"
            out.append((f"{s} shard {i}", s, os.path.join(ws, s, "shards", part, "manifest.json"),
                        first + ["--shard-index", str(i), "--num-shards", str(SHARDS)]))
        out.append((f"{s} reduce", s, os.path.join(ws, s, "manifest.json"),
                    first + ["--reduce", "--num-shards", str(SHARDS)]))
    return out


def sharded_crash_test(lastcot_run, repo, tmp):
    """Part 1's checks for a sharded run (SHARDS tasks per stage and a reduce, run one after the
    other as a scheduler would): kills land mid-shard, mid-reduce and between them; a resume
    re-runs the whole sequence (a re-submitted job chain); a shard or reduce whose work is done
    (its manifest, or the whole stage's, exists) says it is up to date and does nothing; the
    result is byte for byte the single-process reference of part 1."""
    seed = int(os.environ.get("LASTCOT_CRASH_SEED") or random.SystemRandom().randrange(1 << 31))
    want_kills = int(os.environ.get("LASTCOT_CRASH_SHARD_KILLS", "20"))
    budget = float(os.environ.get("LASTCOT_CRASH_SHARD_BUDGET_S", "90"))
    rng = random.Random(seed + 1)
    ref = os.path.join(tmp, "ref")
    src = os.path.join(tmp, "src", "1.0.0")
    if not os.path.isdir(ref):
        fail("sharded crash test: part 1 left no reference")
        return
    bindir = os.path.dirname(lastcot_run)
    ws = os.path.join(tmp, "ws")
    logs = os.path.join(tmp, "logs-sharded")
    os.makedirs(logs, exist_ok=True)
    cmds = sharded_commands(bindir, repo, ws, src)
    ref_tree = tree(ref)
    ref_manifests = {s: read(os.path.join(ref, s, "manifest.json")) for s in STAGES}
    t_part = time.monotonic()

    def run_one(argv, log, kill_after=None):
        """Runs argv; with kill_after, SIGKILLs it after that many seconds. (rc, killed, text)"""
        with open(log, "wb") as lf:
            p = subprocess.Popen(argv, stdout=lf, stderr=subprocess.STDOUT, start_new_session=True)
            killed = False
            if kill_after is not None:
                try:
                    p.wait(timeout=kill_after)
                except subprocess.TimeoutExpired:
                    os.killpg(p.pid, signal.SIGKILL)
                    killed = True
            rc = p.wait(timeout=RUN_TIMEOUT_S)
        return rc, killed and rc == -signal.SIGKILL, read(log).decode(errors="replace")

    # The uninterrupted sharded run: its bytes must already be the single run's.
    shutil.rmtree(ws, ignore_errors=True)
    durations = []
    for n, (label, _, _, argv) in enumerate(cmds):
        t0 = time.monotonic()
        rc, _, text = run_one(argv, os.path.join(logs, f"reference-{n:02d}.log"))
        durations.append(time.monotonic() - t0)
        if rc != 0:
            fail(f"sharded reference: {label} exited {rc}:\n{text[-3000:]}")
            return
    if not compare_trees(tree(ws), ref_tree, "sharded run (uninterrupted) vs the single run"):
        return
    print(f"sharded reference: {len(cmds)} commands in {sum(durations):.2f}s, identical to the "
          f"single run", flush=True)

    landed = collections.Counter()
    kills = trials = runs = 0
    while kills < want_kills and time.monotonic() - t_part < budget:
        trials += 1
        shutil.rmtree(ws, ignore_errors=True)
        kills_left = rng.choice([2, 3, 4])
        stage_ids = {}  # stage -> manifest (inode, mtime) once complete
        for attempt in range(1, 15):
            if attempt == 14:
                fail(f"sharded trial {trials}: did not complete after 13 passes")
                return
            # A pass re-runs the chain from the first stage with work left (its finished shards
            # must say "up to date"); the trial's last pass re-runs all of it, where every
            # command, the complete stages' shards included, must do nothing.
            first_pending = next((n for n, (_, stage, done, _) in enumerate(cmds)
                               if not os.path.exists(done) and
                               not os.path.exists(os.path.join(ws, stage, "manifest.json"))), None)
            if first_pending is None:
                start = 0
            else:
                start = next(n for n, cmd in enumerate(cmds) if cmd[1] == cmds[first_pending][1])
            # The command to kill in this pass: weighted by duration half the time (time spent),
            # uniformly otherwise (short reduces and shards are hit too); its delay within it.
            # Only commands with work left (a done one says "up to date" and exits at once).
            with_work = [n for n, (_, stage, done, _) in enumerate(cmds)
                    if not os.path.exists(done) and
                    not os.path.exists(os.path.join(ws, stage, "manifest.json"))] or [0]
            mode, pick, u = rng.random(), rng.random(), rng.random()
            if mode < 0.5:
                target = rng.choices(with_work, weights=[durations[n] for n in with_work])[0]
            else:
                target = with_work[int(pick * len(with_work))]
            if first_pending is None:
                target = -1  # the final pass runs uninterrupted
            killed_now = False
            for n, (label, stage, done_manifest, argv) in enumerate(cmds):
                if n < start:
                    continue
                runs += 1
                done_before = os.path.exists(done_manifest) or \
                    os.path.exists(os.path.join(ws, stage, "manifest.json"))
                for s in STAGES:
                    m = os.path.join(ws, s, "manifest.json")
                    if os.path.exists(m):
                        st = os.stat(m)
                        if stage_ids.setdefault(s, (st.st_ino, st.st_mtime_ns)) != \
                                (st.st_ino, st.st_mtime_ns):
                            fail(f"sharded trial {trials}: {s}/manifest.json was rewritten after "
                                 f"the stage had completed")
                kill_after = None
                if kills_left > 0 and n == target:
                    kill_after = u * durations[n] * 1.1
                part_dir = os.path.dirname(done_manifest)
                listing = dir_listing(part_dir if "shards" in done_manifest else os.path.join(ws, stage))
                rc, killed, text = run_one(argv, os.path.join(logs, f"t{trials:03d}-a{attempt}-{n:02d}.log"),
                                           kill_after)
                if done_before and not killed and "up to date, nothing to do" not in text:
                    fail(f"sharded trial {trials}: {label} redid completed work:\n{text[-1500:]}")
                if killed:
                    kills += 1
                    kills_left -= 1
                    now = dir_listing(part_dir if "shards" in done_manifest else os.path.join(ws, stage))
                    landed[f"{label} ({'mid' if now != listing else 'before its first write'})"] += 1
                    for s in STAGES:
                        m = os.path.join(ws, s, "manifest.json")
                        if os.path.exists(m) and read(m) != ref_manifests[s]:
                            fail(f"sharded trial {trials}: {s}/manifest.json after killing {label} "
                                 f"differs from the reference's")
                    killed_now = True
                    break  # the chain stops here; the next pass re-runs it from the start
                if rc != 0:
                    fail(f"sharded trial {trials}: {label} exited {rc}:\n{text[-3000:]}")
                    return
            if not killed_now and first_pending is None:
                break  # the full pass over a complete conversion
        tmps = temporaries(ws)
        if tmps:
            fail(f"sharded trial {trials}: temporaries left: {tmps}")
        compare_trees(tree(ws), ref_tree, f"sharded trial {trials}")
    shutil.rmtree(ws, ignore_errors=True)
    print(f"part 1b: {kills} kills of sharded runs in {trials} trials ({runs} commands), "
          f"{time.monotonic() - t_part:.1f}s; where the kills landed:", flush=True)
    for where in sorted(landed):
        print(f"  {landed[where]:3d}  {where}")
    if kills < min(8, want_kills):
        fail(f"only {kills} kills of sharded runs (budget too small for this machine?)")


# --- parts 2 and 3: full disk, read-only ---------------------------------------------------------
def mount_tmpfs(d, size):
    return subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", d],
                          capture_output=True, text=True)


def umount(d):
    if subprocess.run(["umount", d], capture_output=True).returncode != 0:
        subprocess.run(["umount", "-l", d], capture_output=True)


def can_mount(tmp):
    if os.geteuid() != 0:
        return "not root"
    d = os.path.join(tmp, "probe")
    os.makedirs(d)
    r = mount_tmpfs(d, "1m")
    if r.returncode != 0:
        return "cannot mount a tmpfs (no CAP_SYS_ADMIN?): " + (r.stderr or r.stdout).strip()
    umount(d)
    return None


def run_capture(cmd):
    r = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, timeout=RUN_TIMEOUT_S)
    return r.returncode, r.stdout.decode(errors="replace")


def error_lines(text):
    return [l for l in text.splitlines() if " error " in l or "error:" in l.lower()]


def check_error(text, ws, needle, what):
    """An error line that names a file of the workspace and says `needle`."""
    lines = [l for l in error_lines(text) if needle in l and (ws + "/") in l]
    if not lines:
        fail(f"{what}: no error line naming a file under {ws} with '{needle}'; output:\n"
             + text[-2000:])
    else:
        print(f"  {what}: {lines[0].split('] ', 1)[-1][:300]}")


def check_manifests_consistent(ws, what):
    """Every manifest present parses and lists outputs that exist with its sizes and sha256."""
    for s in STAGES:
        m = os.path.join(ws, s, "manifest.json")
        if not os.path.exists(m):
            continue
        try:
            j = json.loads(read(m))
        except ValueError as e:
            fail(f"{what}: {m} does not parse: {e}")
            continue
        for o in j.get("outputs", []):
            p = os.path.join(ws, s, o["file"])
            if not os.path.exists(p):
                fail(f"{what}: {s} manifest lists {o['file']}, which is missing")
            elif os.path.getsize(p) != o["bytes"] or \
                    hashlib.sha256(read(p)).hexdigest() != o["sha256"]:
                fail(f"{what}: {s}/{o['file']} does not match its manifest entry")


def fill(d, leave):
    """Writes d/filler so that about `leave` bytes stay free."""
    st = os.statvfs(d)
    n = max(st.f_bavail * st.f_frsize - leave, 0)
    with open(os.path.join(d, "filler"), "wb") as f:
        block = b"\0" * (1 << 16)
        while n > 0:
            k = min(n, len(block))
            try:
                f.write(block[:k])
                f.flush()
            except OSError:
                break
            n -= k
    return os.statvfs(d).f_bavail * os.statvfs(d).f_frsize


def small_reference(lastcot_run, repo, mnt, tmp, name):
    """The small conversion, run at the workspace path the mounted tests use, then moved away."""
    ws = os.path.join(mnt, "ws")
    cmd = [lastcot_run, os.path.join(repo, "configs", "bridge.yaml"), "--workspace", ws,
           "--input", os.path.join(repo, "tests", "data", "bridge_debug", "1.0.0")] + SETS
    rc, out = run_capture(cmd)
    if rc != 0:
        fail(f"small reference run exited {rc}:\n{out[-2000:]}")
        return cmd, ws, None
    ref = os.path.join(tmp, name)
    os.rename(ws, ref)
    return cmd, ws, tree(ref)


def disk_full_test(lastcot_run, repo, tmp):
    mnt = os.path.join(tmp, "full")
    os.makedirs(mnt)
    cmd, ws, ref_tree = small_reference(lastcot_run, repo, mnt, tmp, "small_ref")
    if ref_tree is None:
        return
    ingest_cmd = cmd + ["--set", "stages=[ingest]"]
    # Free space left after ingest: none (the recipe), and room for keyframes but not validate's
    # report, and for everything but assemble's shard.
    for leave in (0, 200 << 10, 1200 << 10):
        what = f"disk full ({leave >> 10} KiB free after ingest)"
        r = mount_tmpfs(mnt, "8m")
        if r.returncode != 0:
            fail(f"mount: {r.stderr}")
            return
        try:
            rc, out = run_capture(ingest_cmd)
            if rc != 0:
                fail(f"{what}: ingest alone exited {rc}:\n{out[-2000:]}")
                continue
            ingest_before = tree(os.path.join(ws, "ingest"))
            ingest_stats = stats(os.path.join(ws, "ingest"))
            free = fill(mnt, leave)
            rc, out = run_capture(cmd)
            print(f"{what}: {free >> 10} KiB free, exit {rc}")
            if rc == 0:
                fail(f"{what}: the run succeeded (the test needs more data)")
            check_error(out, ws, "No space left on device", what)
            tmps = temporaries(ws)
            if tmps:
                fail(f"{what}: temporaries left: {tmps}")
            check_manifests_consistent(ws, what)
            got = tree(ws)
            for p in got:
                if p == "recipe.json":
                    continue  # the ingest-only recipe when writing the new one failed
                if p not in ref_tree:
                    fail(f"{what}: {p} is not a file of the reference (partial/stray)")
                elif got[p] != ref_tree[p]:
                    fail(f"{what}: {p} differs from the reference (partial?)")
            if tree(os.path.join(ws, "ingest")) != ingest_before or \
                    stats(os.path.join(ws, "ingest")) != ingest_stats:
                fail(f"{what}: ingest's outputs changed")
            done = [s for s in STAGES if os.path.exists(os.path.join(ws, s, "manifest.json"))]
            print(f"  complete stages: {done}")
            os.remove(os.path.join(mnt, "filler"))
            rc, out = run_capture(cmd)
            if rc != 0:
                fail(f"{what}: re-run with room exited {rc}:\n{out[-2000:]}")
            else:
                for s in done:
                    if f"{s}: up to date, nothing to do" not in out:
                        fail(f"{what}: re-run with room ran the complete stage {s} again")
                compare_trees(tree(ws), ref_tree, f"{what}, re-run with room")
                tmps = temporaries(ws)
                if tmps:
                    fail(f"{what}, re-run with room: temporaries left: {tmps}")
        finally:
            umount(mnt)


def read_only_test(lastcot_run, repo, tmp):
    mnt = os.path.join(tmp, "ro")
    os.makedirs(mnt)
    cmd, ws, ref_tree = small_reference(lastcot_run, repo, mnt, tmp, "ro_ref")
    if ref_tree is None:
        return
    r = mount_tmpfs(mnt, "32m")
    if r.returncode != 0:
        fail(f"mount: {r.stderr}")
        return
    try:
        rc, out = run_capture(cmd)
        if rc != 0:
            fail(f"read-only: the run on the tmpfs exited {rc}:\n{out[-2000:]}")
            return
        before_tree, before_stats = tree(ws), stats(ws)
        r = subprocess.run(["mount", "-o", "remount,ro", mnt], capture_output=True, text=True)
        if r.returncode != 0:
            fail(f"remount,ro: {r.stderr}")
            return
        rc, out = run_capture(cmd + ["--force"])
        print(f"read-only, lastcot-run --force: exit {rc}")
        if rc == 0:
            fail("read-only: lastcot-run --force succeeded")
        check_error(out, ws, "Read-only file system", "read-only, lastcot-run --force")
        stage_tool = os.path.join(os.path.dirname(lastcot_run), "lastcot-assemble")
        if os.path.exists(stage_tool):
            rc, out = run_capture([stage_tool, "--workspace", ws, "--force"])
            print(f"read-only, lastcot-assemble --force: exit {rc}")
            if rc == 0:
                fail("read-only: lastcot-assemble --force succeeded")
            check_error(out, ws, "Read-only file system", "read-only, lastcot-assemble --force")
        rc, out = run_capture(cmd)
        print(f"read-only, lastcot-run (up to date): exit {rc}")
        if rc != 0:
            fail(f"read-only: an up-to-date re-run exited {rc}:\n{out[-2000:]}")
        if tree(ws) != before_tree or stats(ws) != before_stats:
            fail("read-only: the workspace changed")
        compare_trees(tree(ws), ref_tree, "read-only")
    finally:
        umount(mnt)


def main():
    lastcot_run, repo = os.path.abspath(sys.argv[1]), os.path.abspath(sys.argv[2])
    t0 = time.monotonic()
    tmp = tempfile.mkdtemp(prefix="lastcot_crash_")
    try:
        crash_test(lastcot_run, repo, tmp)
        sharded_crash_test(lastcot_run, repo, tmp)
        why = can_mount(tmp)
        if why:
            print(f"SKIP: disk-full and read-only tests: {why}")
        else:
            disk_full_test(lastcot_run, repo, tmp)
            read_only_test(lastcot_run, repo, tmp)
    finally:
        if not failures:
            shutil.rmtree(tmp, ignore_errors=True)
        else:
            print(f"(kept {tmp} for inspection)")
    print(f"total {time.monotonic() - t0:.1f}s")
    if failures:
        print(f"{len(failures)} failure(s)")
        sys.exit(1)
    print("OK")


if __name__ == "__main__":
    main()
