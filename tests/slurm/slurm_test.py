#!/usr/bin/python3
"""lastcot-run --slurm on a real single-node Slurm cluster started here (../shared/docs/slurm-local.md).

    /usr/bin/python3 tests/slurm/slurm_test.py TOOLS_DIR SOURCE_DIR

Starts slurmctld and slurmd by hand (config, state, spool and logs in a temp dir, ports of its
own; munged is started only when none answers), waits for the node to be idle, runs

    lastcot-run configs/bridge.yaml -w WS --input tests/data/bridge_debug/1.0.0 --slurm --num-shards 4 --wait

and checks that
  * the chain is one job per stage, every stage as a 4-task array plus a reduce job, each job
    afterok on the one before (scontrol, while pending);
  * keyframes really ran as 4 array tasks: each task's log names its shard (0000I-of-00004) and
    slurmctld's log shows the 4 tasks JobId=A_0 .. A_3 ending with status 0 (the same for any
    other array stage), and its reduce merged 4 shards;
  * every file of the workspace is byte-identical to a plain local lastcot-run's, except the job
    logs under WS/slurm/ (they exist only in Slurm mode and hold host names and job ids).
Then it stops the daemons by their pid files and removes the temp dir, also on failure. Prints
"SKIP: ..." and exits 0 when Slurm or munge is not installed or the cluster cannot start.
"""
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time


def log(msg):
    print(msg, flush=True)


def skip(msg):
    log("SKIP: " + msg)
    sys.exit(0)


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def munge_ok():
    try:
        enc = subprocess.run(["munge", "-n"], capture_output=True, timeout=10)
        if enc.returncode != 0:
            return False
        dec = subprocess.run(["unmunge"], input=enc.stdout, capture_output=True, timeout=10)
        return dec.returncode == 0 and b"Success" in dec.stdout
    except (OSError, subprocess.TimeoutExpired):
        return False


def read(path):
    try:
        with open(path, errors="replace") as f:
            return f.read()
    except OSError:
        return ""


def stop_pidfile(path, name):
    text = read(path).strip()
    if not text.isdigit():
        return
    pid = int(text)
    try:
        os.kill(pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    for _ in range(100):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.1)
    log(f"slurm_test: {name} (pid {pid}) did not stop on SIGTERM, killing it")
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


class Cluster:
    def __init__(self):
        self.tmp = tempfile.mkdtemp(prefix="lastcot_slurm_")
        self.conf = os.path.join(self.tmp, "slurm.conf")
        self.env = dict(os.environ, SLURM_CONF=self.conf)
        self.started_munged = None  # munged's pid file when this test started it
        self.pidfiles = []

    def start(self):
        """Returns None when the cluster is up, else why it could not start (a SKIP)."""
        if not munge_ok():
            if os.geteuid() != 0:
                return "munge does not answer and this is not root (cannot start munged)"
            if not os.path.exists("/etc/munge/munge.key") and shutil.which("mungekey"):
                subprocess.run(["mungekey", "-c"], capture_output=True)
            os.makedirs("/run/munge", exist_ok=True)
            subprocess.run(["chown", "munge:munge", "/run/munge"], capture_output=True)
            r = subprocess.run(["munged", "--force"], capture_output=True, text=True)
            if r.returncode != 0:
                return "munged does not start: " + (r.stderr or r.stdout).strip()
            self.started_munged = "/run/munge/munged.pid"
            for _ in range(50):
                if munge_ok():
                    break
                time.sleep(0.1)
            else:
                return "munged started but munge -n | unmunge fails"
        host = subprocess.run(["hostname"], capture_output=True, text=True).stdout.strip()
        if not host:
            return "no hostname"
        t = self.tmp
        for d in ("state", "spool", "log"):
            os.makedirs(os.path.join(t, d))
        cpus = max(1, min(os.cpu_count() or 1, 2))
        ctld_port, d_port = free_port(), free_port()
        while d_port == ctld_port:
            d_port = free_port()
        conf = f"""ClusterName=lastcottest
SlurmctldHost={host}(127.0.0.1)
SlurmctldPort={ctld_port}
SlurmdPort={d_port}
AuthType=auth/munge
StateSaveLocation={t}/state
SlurmdSpoolDir={t}/spool
SlurmctldPidFile={t}/slurmctld.pid
SlurmdPidFile={t}/slurmd.pid
SlurmctldLogFile={t}/log/slurmctld.log
SlurmdLogFile={t}/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
SlurmUser=root
SlurmdUser=root
MinJobAge=600
NodeName={host} NodeAddr=127.0.0.1 CPUs={cpus} RealMemory=1000 State=UNKNOWN
PartitionName=debug Nodes={host} Default=YES MaxTime=INFINITE State=UP
"""
        with open(self.conf, "w") as f:
            f.write(conf)
        for daemon, pidfile in (("slurmctld", "slurmctld.pid"), ("slurmd", "slurmd.pid")):
            self.pidfiles.append((os.path.join(t, pidfile), daemon))
            r = subprocess.run([daemon, "-f", self.conf], env=self.env, capture_output=True,
                               text=True, timeout=60)
            if r.returncode != 0:
                return f"{daemon} does not start (exit {r.returncode}): {(r.stderr or r.stdout).strip()}"
        deadline = time.time() + 60
        state = ""
        while time.time() < deadline:
            r = subprocess.run(["sinfo", "-h", "-N", "-o", "%T"], env=self.env, capture_output=True,
                               text=True, timeout=30)
            state = r.stdout.strip()
            if state == "idle":
                return None
            time.sleep(0.5)
        return (f"the node did not become idle in 60 s (sinfo: '{state}');\nslurmctld.log:\n"
                + read(f"{t}/log/slurmctld.log")[-2000:] + "\nslurmd.log:\n"
                + read(f"{t}/log/slurmd.log")[-2000:])

    def stop(self):
        for pidfile, name in reversed(self.pidfiles):
            stop_pidfile(pidfile, name)
        if self.started_munged:
            stop_pidfile(self.started_munged, "munged")
        shutil.rmtree(self.tmp, ignore_errors=True)


def tree(root, exclude_top=()):
    files = {}
    for d, dirs, names in os.walk(root):
        rel_d = os.path.relpath(d, root)
        if rel_d == ".":
            dirs[:] = [x for x in dirs if x not in exclude_top]
        for n in names:
            p = os.path.join(d, n)
            files[os.path.relpath(p, root)] = p
    return files


def main():
    if len(sys.argv) != 3:
        sys.exit("usage: slurm_test.py TOOLS_DIR SOURCE_DIR")
    tools, src = os.path.abspath(sys.argv[1]), os.path.abspath(sys.argv[2])
    missing = [b for b in ("slurmctld", "slurmd", "sbatch", "sinfo", "scontrol", "munge",
                           "unmunge", "munged") if shutil.which(b) is None]
    if missing:
        skip("not installed: " + ", ".join(missing) + " (apt-get install slurm-wlm munge)")
    t0 = time.time()
    cluster = Cluster()
    try:
        why = cluster.start()
        if why:
            skip("the local Slurm cluster cannot start: " + why)
        t_up = time.time()
        log(f"slurm_test: cluster up in {t_up - t0:.1f} s ({cluster.tmp})")
        run(tools, src, cluster)
        log(f"slurm_test: PASS (whole test {time.time() - t0:.1f} s)")
    finally:
        cluster.stop()


def fail(msg):
    log("FAIL: " + msg)
    sys.exit(1)


def run(tools, src, cluster):
    ws_slurm = os.path.join(cluster.tmp, "ws_slurm")
    ws_local = os.path.join(cluster.tmp, "ws_local")
    cmd = [os.path.join(tools, "lastcot-run"), "configs/bridge.yaml", "-w", ws_slurm,
           "--input", "tests/data/bridge_debug/1.0.0", "--slurm", "--num-shards", "4", "--wait"]

    # The dependencies the controller showed for each job id while the chain ran.
    seen = {}
    stop = threading.Event()

    def watch():
        while not stop.is_set():
            r = subprocess.run(["scontrol", "show", "job", "-o"], env=cluster.env,
                               capture_output=True, text=True)
            for line in r.stdout.splitlines():
                m = re.search(r"JobId=(\d+) .*Dependency=(\S+)", line)
                if m:
                    seen.setdefault(m.group(1), set()).add(m.group(2))
            stop.wait(0.2)

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    t = time.time()
    r = subprocess.run(cmd, cwd=src, env=cluster.env, capture_output=True, text=True, timeout=900)
    t_slurm = time.time() - t
    stop.set()
    watcher.join()
    log(f"slurm_test: lastcot-run --slurm --num-shards 4 --wait: exit {r.returncode} in {t_slurm:.1f} s")
    logs = os.path.join(ws_slurm, "slurm")
    if r.returncode != 0:
        for f in sorted(os.listdir(logs)) if os.path.isdir(logs) else []:
            log(f"--- {f}\n" + read(os.path.join(logs, f)))
        log("--- slurmctld.log (end)\n" + read(os.path.join(cluster.tmp, "log/slurmctld.log"))[-3000:])
        fail(f"lastcot-run --slurm exited {r.returncode}\nstdout:\n{r.stdout}\nstderr:\n{r.stderr}")

    # The job ids lastcot-run printed: "<name> <id>[ array=0-3]", in chain order. Each stage of
    # the local order once, every one as a 4-task array followed by "<stage>-reduce".
    jobs = [l.split() for l in r.stdout.splitlines() if l.strip()]
    names = [j[0] for j in jobs]
    ids = {j[0]: j[1] for j in jobs}
    arrays = [j[0] for j in jobs if j[2:] == ["array=0-3"]]
    stages = ["ingest", "keyframes", "tokenize", "assemble"]
    want = []
    for st in stages:
        want += [st, st + "-reduce"]
    if names != want or arrays != stages:
        fail(f"job chain {names} (arrays {arrays}), expected {want}, every stage an array\n{r.stdout}")

    # Dependencies: each job afterok on the one before (scontrol's view while it was pending).
    for prev, cur in zip(names, names[1:]):
        deps = sorted(seen.get(ids[cur], ()))
        if not any(d.startswith(f"afterok:{ids[prev]}") for d in deps):
            fail(f"{cur} (job {ids[cur]}) was never seen depending on afterok:{ids[prev]}: {deps}")

    # The arrays ran as 4 tasks: 4 task logs, 4 successful ends in slurmctld's log; keyframes'
    # task logs name their shard and its reduce merged the 4 parts.
    ctld = read(os.path.join(cluster.tmp, "log/slurmctld.log"))
    for st in arrays:
        array = ids[st]
        for i in range(4):
            task_log = os.path.join(logs, f"{st}-{array}_{i}.out")
            text = read(task_log)
            part = f"{i:05d}-of-00004"
            if f"array task {i} of 4" not in text or (st == "keyframes" and part not in text):
                fail(f"{st} array task {i}: its log {task_log} does not show shard {part}:\n{text}")
            if not re.search(rf"JobId={array}_{i}\(\d+\).*WEXITSTATUS 0", ctld):
                fail(f"slurmctld.log shows no successful end of {st} task JobId={array}_{i}:\n{ctld[-3000:]}")
    reduce_log = read(os.path.join(logs, f"keyframes-reduce-{ids['keyframes-reduce']}.out"))
    if "merged 4 shards" not in reduce_log:
        fail("the reduce job did not merge 4 shards:\n" + reduce_log)
    ingest_log = read(os.path.join(logs, f"ingest-{ids['ingest']}_0.out" if "ingest" in arrays
                                   else f"ingest-{ids['ingest']}.out"))
    if "--recipe configs/bridge.yaml" not in ingest_log or "--input tests/data/bridge_debug/1.0.0" not in ingest_log:
        fail("the ingest job did not get --recipe/--input:\n" + ingest_log)
    log(f"slurm_test: chain {' -> '.join(f'{n}:{ids[n]}' for n in names)}; arrays of 4 tasks: "
        f"{', '.join(arrays)}")

    # The same recipe run locally: every file byte-identical. Excluded: WS/slurm/ (the job logs,
    # written only in Slurm mode: host names, job ids). Nothing else is excluded.
    t = time.time()
    r = subprocess.run([os.path.join(tools, "lastcot-run"), "configs/bridge.yaml", "-w", ws_local,
                        "--input", "tests/data/bridge_debug/1.0.0", "-q"], cwd=src,
                       capture_output=True, text=True, timeout=900)
    log(f"slurm_test: local lastcot-run: exit {r.returncode} in {time.time() - t:.1f} s")
    if r.returncode != 0:
        fail("local lastcot-run failed:\n" + r.stderr)
    a, b = tree(ws_slurm, exclude_top=("slurm",)), tree(ws_local)
    if sorted(a) != sorted(b):
        fail(f"file lists differ: only Slurm {sorted(set(a) - set(b))}, only local {sorted(set(b) - set(a))}")
    if any(p.startswith("keyframes/shards") for p in a):
        fail("keyframes/shards left behind")
    different = []
    for rel in sorted(a):
        with open(a[rel], "rb") as fa, open(b[rel], "rb") as fb:
            if fa.read() != fb.read():
                different.append(rel)
    if different:
        fail("files differ between the Slurm and the local run: " + ", ".join(different))
    log(f"slurm_test: {len(a)} workspace files byte-identical to the local run (WS/slurm/ job logs excluded)")

    # A stage that cannot run stops the chain: ingest of a missing input exits 2, the jobs after
    # it are cancelled (--kill-on-invalid-dep), and --wait returns 2. --sbatch-args reaches sbatch.
    ws_bad = os.path.join(cluster.tmp, "ws_bad")
    t = time.time()
    r = subprocess.run([os.path.join(tools, "lastcot-run"), "configs/bridge.yaml", "-w", ws_bad,
                        "--input", os.path.join(cluster.tmp, "no_such_input"), "--slurm",
                        "--num-shards", "2", "--wait", "--sbatch-args", "--time=10 --comment='a b'"],
                       cwd=src, env=cluster.env, capture_output=True, text=True, timeout=300)
    if r.returncode != 2 or "job " not in r.stderr or "(ingest) ended FAILED" not in r.stderr:
        fail(f"a failing ingest job: lastcot-run --wait exited {r.returncode}, expected 2:\n{r.stderr}")
    if os.path.exists(os.path.join(ws_bad, "keyframes")) or os.path.exists(os.path.join(ws_bad, "tokenize")):
        fail("stages after the failed ingest ran")
    first = r.stdout.split()[1]
    q = subprocess.run(["scontrol", "show", "job", "-o", first], env=cluster.env, capture_output=True, text=True)
    if "TimeLimit=00:10:00" not in q.stdout or "Comment=a b" not in q.stdout:
        fail("--sbatch-args did not reach sbatch: " + q.stdout)
    for _ in range(50):
        q = subprocess.run(["squeue", "-h", "-o", "%i %T"], env=cluster.env, capture_output=True, text=True)
        if not q.stdout.strip():
            break
        time.sleep(0.2)
    else:
        fail("jobs left in the queue after the failed chain: " + q.stdout)
    log(f"slurm_test: a failing ingest job stops the chain, --wait exits 2 ({time.time() - t:.1f} s)")


if __name__ == "__main__":
    main()
