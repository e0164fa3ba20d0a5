#!/usr/bin/env python3
"""The soak run of `tools/bench --soak MINUTES`.

  soak.py run MINUTES      on a machine with vcan0 up (natively, or inside tools/vcan-vm):
                           `finsim can`, `finforced`, finlog rotating its files, an attached
                           `finctl attach` and a scripted operator changing setpoints every 3 s,
                           for MINUTES; samples every process's resident memory and open file
                           descriptors every 10 s from 30 s on; writes target/bench/soak.json.
  soak.py report JSON DOC  puts the soak section into DOC (docs/bench.md) between its
                           `<!-- soak -->` markers (appended when there are none).

Real time (SCHED_FIFO when allowed) where the kernel has vcan natively; lock-step inside a VM
(software emulation cannot hold a 400 Hz schedule: docs/bench.md's real-time vcan run there
overruns most cycles), where every cycle still crosses vcan0 and every process runs as on the
vehicle. The closed files finlog leaves are deleted as it goes (the newest two kept), as a
vehicle's log rotation would; finlog's own stop line counts every missed cycle.
"""
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

REL = Path("target/release")
OUT = Path("target/bench")
WORK = Path("target/soak")
PERIOD_S = 3.0
SAMPLE_S = 10.0
WARMUP_S = 30.0

# the scripted operator: one command every PERIOD_S, round and round
OPERATOR = [
    ["set", "--link", "3", "--ks", "80000"],
    ["swim", "--freq", "1.2"],
    ["set", "--link", "3", "--x0-amp-mm", "3.0"],
    ["set", "--link", "3", "--ks", "60000"],
    ["swim", "--freq", "0.8"],
    ["set", "--link", "3", "--x0-amp-mm", "4.14"],
    ["set", "--link", "3", "--ks", "40000"],
    ["swim", "--freq", "1.0"],
    ["status", "--json"],
]


def wait_line(path, what, timeout=60.0, proc=None):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if what in path.read_text(errors="replace"):
            return
        if proc is not None and proc.poll() is not None:
            break
        time.sleep(0.1)
    sys.exit(f"soak: {path} never said {what!r}:\n{path.read_text(errors='replace')[-2000:]}")


def spawn(name, args, ready=None, stdout=subprocess.DEVNULL):
    err = WORK / f"{name}.log"
    p = subprocess.Popen(args, stdout=stdout, stderr=open(err, "w"))
    if ready:
        wait_line(err, ready, proc=p)
    return p, err


def status(pid):
    rss = None
    try:
        for line in open(f"/proc/{pid}/status"):
            if line.startswith("VmRSS:"):
                rss = int(line.split()[1])
        fds = len(os.listdir(f"/proc/{pid}/fd"))
    except (FileNotFoundError, ProcessLookupError):
        return None
    return rss, fds


def virtualised():
    return "hypervisor" in open("/proc/cpuinfo").read()


def rotate(logs):
    """Delete finlog's closed files but the newest two (finlog writes the newest)."""
    files = sorted(logs.glob("*.mcap"), key=lambda p: p.stat().st_mtime)
    for f in files[:-2]:
        f.unlink()
    return max(len(files) - 2, 0)


def run(minutes):
    WORK.mkdir(parents=True, exist_ok=True)
    shutil.rmtree(WORK, ignore_errors=True)
    WORK.mkdir(parents=True)
    OUT.mkdir(parents=True, exist_ok=True)
    logs = WORK / "logs"
    logs.mkdir(exist_ok=True)
    lockstep = virtualised() or os.environ.get("FINFORCE_SOAK_LOCKSTEP") == "1"
    # its own copies: a rebuild meanwhile does not change what the soak runs
    global REL
    bin_dir = WORK / "bin"
    bin_dir.mkdir(exist_ok=True)
    for b in ["finsim", "finforced", "finlog", "finctl"]:
        shutil.copy2(REL / b, bin_dir / b)
    REL = bin_dir
    cfg = WORK / "finforced.toml"
    text = Path("systemd/finforced.toml").read_text()
    text = re.sub(r'^interface = .*$', 'interface = "vcan0"', text, flags=re.M)
    # the stiffness tools/demo sets live with the tail swimming (docs/control.md: at
    # 20 kN/m the neighbours swing link 3 into its end stops)
    text = text.replace("ks_n_per_m = 20000.0", "ks_n_per_m = 60000.0")
    cfg.write_text(text)
    ls = ["--lockstep"] if lockstep else []
    procs = {}
    procs["emulator"] = spawn("emulator", [REL / "finsim", "can", "--iface", "vcan0", *ls], "ready on")
    procs["finlog"] = spawn("finlog", [REL / "finlog", "--out", logs, "--rotate-mb", "16"], "subscribed")
    procs["daemon"] = spawn("daemon", [REL / "finforced", "--config", cfg, "--iface", "vcan0", *ls], "READY")
    attach_out = open(WORK / "attach.txt", "w")
    procs["finctl-attach"] = spawn("finctl-attach", [REL / "finctl", "attach"], None, stdout=attach_out)
    samples = {name: [] for name in procs}
    ops = {"sent": 0, "failed": 0, "errors": []}
    deleted = 0
    t0 = time.monotonic()
    end = t0 + minutes * 60
    # the first sample after a warm-up: every process attached, its buffers allocated
    next_sample = t0 + WARMUP_S
    k = 0
    while time.monotonic() < end:
        now = time.monotonic()
        if now >= next_sample:
            for name, (p, _) in procs.items():
                s = status(p.pid)
                if s is not None:
                    samples[name].append([round(now - t0, 1), s[0], s[1]])
            deleted += rotate(logs)
            next_sample += SAMPLE_S
        dead = [n for n, (p, _) in procs.items() if p.poll() is not None]
        if dead:
            break
        cmd = OPERATOR[k % len(OPERATOR)]
        k += 1
        ops["sent"] += 1
        try:
            r = subprocess.run([REL / "finctl", *cmd], capture_output=True, text=True, timeout=30)
            error = r.stderr.strip()[-300:] if r.returncode != 0 else None
        except subprocess.TimeoutExpired:
            error = "no exit within 30 s"
        if error is not None:
            ops["failed"] += 1
            if len(ops["errors"]) < 5:
                ops["errors"].append(f"finctl {' '.join(cmd)}: {error}")
        time.sleep(max(0.0, PERIOD_S - (time.monotonic() - now)))
    elapsed = time.monotonic() - t0
    dead = {n: p.returncode for n, (p, _) in procs.items() if p.poll() is not None}
    # stop: the viewer, the daemon (its last cycle neutral), the logger, the emulator
    for name in ["finctl-attach", "daemon", "finlog", "emulator"]:
        p, _ = procs[name]
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(timeout=60)
            except subprocess.TimeoutExpired:
                p.kill()
    text = {n: err.read_text(errors="replace") for n, (_, err) in procs.items()}
    daemon_stop = re.search(r"stopped after (\d+) cycles, (\d+) overruns", text["daemon"])
    finlog_stop = re.search(r"stopped: (\d+) samples in (\d+) file\(s\).*?, (\d+) missed cycles, (\d+) daemon restart", text["finlog"])
    faults = [l.strip() for l in text["daemon"].splitlines() if "FAULT" in l or "e-stop LATCHED" in l]
    result = {
        "minutes": round(elapsed / 60, 2),
        "lockstep": lockstep,
        "kernel": os.uname().release,
        "virtualised": virtualised(),
        "dead_early": dead if dead and elapsed < minutes * 60 - 1 else {},
        "cycles": int(daemon_stop.group(1)) if daemon_stop else None,
        "overruns": int(daemon_stop.group(2)) if daemon_stop else None,
        "log_samples": int(finlog_stop.group(1)) if finlog_stop else None,
        "log_files": int(finlog_stop.group(2)) if finlog_stop else None,
        "missed_cycles": int(finlog_stop.group(3)) if finlog_stop else None,
        "daemon_restarts": int(finlog_stop.group(4)) if finlog_stop else None,
        "log_files_deleted": deleted,
        "faults": faults,
        "operator": ops,
        "exit": {n: p.returncode for n, (p, _) in procs.items()},
        "samples": samples,
    }
    (OUT / "soak.json").write_text(json.dumps(result, indent=1))
    print(f"soak: {result['cycles']} cycles, {result['missed_cycles']} missed, {len(faults)} faults; target/bench/soak.json")


def flat(samples, col):
    """First vs last 10 % of the samples of column `col`: their means and the change, %."""
    n = max(1, len(samples) // 10)
    a = sum(s[col] for s in samples[:n]) / n
    b = sum(s[col] for s in samples[-n:]) / n
    return a, b, (b - a) / a * 100 if a else 0.0


def mark(ok):
    return "met" if ok else "**MISSED**"


def report(path, doc):
    r = json.loads(Path(path).read_text())
    mode = "lock-step (a VM: no 400 Hz schedule under software emulation)" if r["lockstep"] else "real time"
    lines = [
        "<!-- soak -->",
        "## Soak",
        "",
        f"`tools/bench --soak {round(r['minutes'])}`: `finsim can`, `finforced`, finlog rotating (16 MB files, closed "
        f"ones deleted as it goes, the newest two kept), `finctl attach` and a scripted operator sending a `finctl` "
        f"command every 3 s, for {r['minutes']} minutes on vcan0, {mode}; kernel {r['kernel']}.",
        "",
        "| figure | measured | goal | |",
        "|---|---|---|---|",
    ]
    ok_missed = r["missed_cycles"] == 0 and r["log_samples"] is not None and r["cycles"] is not None
    lines.append(
        f"| cycles run / logged / missed in the log | {r['cycles']} / {r['log_samples']} / {r['missed_cycles']} "
        f"| 0 missed | {mark(ok_missed)} |"
    )
    if not r["lockstep"]:
        lines.append(f"| overruns | {r['overruns']} | 0 | {mark(r['overruns'] == 0)} |")
    lines.append(f"| faults and e-stops | {len(r['faults'])} | 0 | {mark(not r['faults'])} |")
    op = r["operator"]
    lines.append(f"| operator commands sent / failed | {op['sent']} / {op['failed']} | 0 failed | {mark(op['failed'] == 0)} |")
    early = r["dead_early"]
    lines.append(f"| processes that died early | {early or 'none'} | none | {mark(not early)} |")
    for name, s in r["samples"].items():
        if len(s) < 2:
            lines.append(f"| {name}: samples | {len(s)} | | **MISSED** |")
            continue
        a, b, g = flat(s, 1)
        lines.append(
            f"| {name}: resident memory, first vs last 10 % | {a:.0f} kB -> {b:.0f} kB ({g:+.1f} %) "
            f"| flat (within 5 %) | {mark(abs(g) <= 5)} |"
        )
        fa, fb = s[0][2], s[-1][2]
        fmax = max(x[2] for x in s)
        lines.append(
            f"| {name}: open file descriptors, first / last / most | {fa} / {fb} / {fmax} | no growth "
            f"| {mark(fb <= fa and fmax <= fa + 2)} |"
        )
    if r["faults"]:
        lines += ["", "Faults:", ""] + [f"- `{f}`" for f in r["faults"][:10]]
    if op["errors"]:
        lines += ["", "Failed commands:", ""] + [f"- `{e}`" for e in op["errors"]]
    lines.append(
        f"\nSamples every 10 s from 30 s on ({max(len(s) for s in r['samples'].values())} per process: the first "
        f"30 s are start-up, attaching and allocating); "
        f"raw figures in `target/bench/soak.json`. Not part of `tools/test`."
    )
    lines.append("<!-- /soak -->")
    block = "\n".join(lines) + "\n"
    d = Path(doc)
    text = d.read_text() if d.exists() else ""
    if "<!-- soak -->" in text:
        text = re.sub(r"<!-- soak -->.*?<!-- /soak -->\n?", lambda _: block, text, flags=re.S)
    else:
        text = text.rstrip("\n") + "\n\n" + block
    d.write_text(text)
    print(block)


def main():
    a = sys.argv[1:]
    if len(a) == 2 and a[0] == "run":
        try:
            minutes = float(a[1])
        except ValueError:
            sys.exit(f"soak: MINUTES {a[1]!r} is not a number")
        if not (0 < minutes <= 7 * 24 * 60):
            sys.exit(f"soak: MINUTES {a[1]}: must be more than 0 and at most a week")
        run(minutes)
    elif len(a) == 3 and a[0] == "report":
        report(a[1], a[2])
    else:
        sys.exit(__doc__)


if __name__ == "__main__":
    main()
