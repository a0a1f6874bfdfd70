#!/usr/bin/env python3
"""Soak run: trains an experiment for a given time while killing its processes one at a
time (SIGKILL of a random role, or SIGSTOP of an actor, which its heartbeats then report as
hung), and samples every role's resident memory and the run's shared memory as it goes.

    python3 deploy/soak/soak.py [--minutes 30] [--fault-every-s 60] [--sample-every-s 10]
                                [--experiment deploy/experiments/soak.yaml] [--armrl PATH]

Writes <run dir>/soak.csv (one row per sample: time, role, pid, RSS in KiB; and a row per
sample for shared memory, role "shm") and <run dir>/soak.json (faults injected, restarts
counted by the supervisor, and per role the RSS at the end of the first tenth of the run,
at the end and its maximum), and prints the same summary. Exits 1 if replay lost or
duplicated a step, or an actor's steps sent are not all inserted (less those a real-time
actor let go, counted). Python standard library only.
"""

import argparse
import json
import os
import random
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

ROLE = re.compile(r"role (replay|learner|recorder|actor --id \d+)")


def role_pids(run_dir):
    """{role name: pid} of the live processes of the run."""
    out = {}
    for p in Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            cmd = (p / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if f"--run-dir {run_dir}" not in cmd:
            continue
        m = ROLE.search(cmd)
        if m:
            out[m.group(1).replace("actor --id ", "actor-")] = int(p.name)
    return out


def rss_kib(pid):
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return None


def state(pid):
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[1][0]
    except OSError:
        return None


def shm_kib():
    prefix = f"armrl{os.getuid()}_"
    total = 0
    for f in Path("/dev/shm").iterdir():
        if f.name.startswith(prefix):
            try:
                total += f.stat().st_blocks * 512
            except OSError:
                pass
    return total // 1024


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--fault-every-s", type=float, default=60.0)
    ap.add_argument("--sample-every-s", type=float, default=10.0)
    ap.add_argument("--experiment", default="deploy/experiments/soak.yaml")
    ap.add_argument("--runs-dir", default="runs")
    ap.add_argument("--armrl", default="target/debug/armrl")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    rng = random.Random(args.seed)

    runs = Path(args.runs_dir).resolve()
    before = set(runs.glob("soak/*")) if runs.exists() else set()
    train = subprocess.Popen(
        [args.armrl, "train", args.experiment, "--runs-dir", str(runs), "--quiet"],
        stderr=subprocess.PIPE, text=True)
    run_dir = None
    t0 = time.time()
    while run_dir is None:
        new = set(runs.glob("soak/*")) - before if runs.exists() else set()
        if new:
            run_dir = sorted(new)[-1]
        elif time.time() - t0 > 60 or train.poll() is not None:
            sys.exit(f"soak: no run directory appeared: {train.stderr.read()}")
        time.sleep(0.2)
    print(f"soak: run {run_dir}, {args.minutes} min, a fault every {args.fault_every_s} s",
          flush=True)

    samples = open(run_dir / "soak.csv", "w")
    samples.write("t_s,role,pid,rss_kib\n")
    faults = []
    stopped = {}  # pid -> role, SIGSTOPped, waiting for the supervisor to notice
    end = t0 + 60 * args.minutes
    next_sample = next_fault = time.time() + args.fault_every_s
    next_sample = time.time()
    while time.time() < end:
        if train.poll() is not None:
            sys.exit(f"soak: armrl train ended early ({train.returncode}): {train.stderr.read()}")
        now = time.time()
        pids = role_pids(run_dir)
        if now >= next_sample:
            for role, pid in sorted(pids.items()):
                kib = rss_kib(pid)
                if kib is not None and state(pid) != "T":
                    samples.write(f"{now - t0:.1f},{role},{pid},{kib}\n")
            samples.write(f"{now - t0:.1f},shm,0,{shm_kib()}\n")
            samples.flush()
            next_sample = now + args.sample_every_s
        if now >= next_fault and pids:
            role = rng.choice(sorted(pids))
            pid = pids[role]
            if role.startswith("actor") and rng.random() < 0.3:
                os.kill(pid, signal.SIGSTOP)
                kind = "SIGSTOP (hang)"
            else:
                os.kill(pid, signal.SIGKILL)
                kind = "SIGKILL"
            faults.append({"t_s": round(now - t0, 1), "role": role, "pid": pid, "fault": kind})
            print(f"soak: [{now - t0:7.0f} s] {kind} {role} (pid {pid})", flush=True)
            next_fault = now + args.fault_every_s
        time.sleep(0.5)

    train.send_signal(signal.SIGINT)
    err = train.communicate(timeout=120)[1]
    summary = json.loads((run_dir / "summary.json").read_text())

    # Per role: RSS at the end of the first tenth, at the end, and the maximum.
    rows = [l.split(",") for l in (run_dir / "soak.csv").read_text().splitlines()[1:]]
    by_role = {}
    for t, role, _pid, kib in rows:
        by_role.setdefault(role, []).append((float(t), int(kib)))
    warm = 0.1 * 60 * args.minutes
    memory = {}
    for role, pts in sorted(by_role.items()):
        after = [k for t, k in pts if t >= warm] or [pts[-1][1]]
        memory[role] = {"kib_after_warmup": after[0], "kib_end": pts[-1][1],
                        "kib_max_after_warmup": max(after), "samples": len(pts)}
    deaths = summary.get("deaths", [])
    # Per actor: the steps it numbered (sent) against those replay inserted, when the
    # actor's last process left its summary.
    inserted = (summary.get("replay") or {}).get("inserts_per_actor") or []
    accounts = []
    for actor in summary.get("actors", []):
        i, sent = actor.get("actor_id"), actor.get("steps_sent")
        if sent is not None and i is not None and i < len(inserted):
            accounts.append({"actor_id": i, "sent": sent, "inserted": inserted[i],
                             "kept_dropped": actor.get("kept_dropped", 0)})
    report = {
        "run_dir": str(run_dir),
        "minutes": args.minutes,
        "exit_code": train.returncode,
        "status": summary.get("status"),
        "env_steps": summary.get("env_steps"),
        "updates": summary.get("updates"),
        "faults_injected": len(faults),
        "deaths_seen_by_supervisor": len(deaths),
        "restarts": summary.get("restarts"),
        "failure": summary.get("failure"),
        "replay_lost_total": summary.get("replay", {}).get("lost_total"),
        "replay_duplicates_total": summary.get("replay", {}).get("duplicates_total"),
        "actors_sent_inserted": accounts,
        "memory": memory,
        "faults": faults,
    }
    (run_dir / "soak.json").write_text(json.dumps(report, indent=1))
    print(json.dumps({k: v for k, v in report.items() if k != "faults"}, indent=1))
    if train.returncode not in (0, 130):
        print(err, file=sys.stderr)
        sys.exit(1)
    # Replay acknowledges only what its log has on disk and actors send again what it had
    # not: no fault may lose a step or store one twice.
    if report["replay_lost_total"] or report["replay_duplicates_total"]:
        print("soak: replay lost or duplicated steps", file=sys.stderr)
        sys.exit(1)
    short = [a for a in accounts if a["inserted"] + a["kept_dropped"] != a["sent"]]
    if short:
        print(f"soak: actors whose steps sent were not all inserted: {short}", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main()
