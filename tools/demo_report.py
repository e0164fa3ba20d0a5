"""Writes docs/demo.md from a `tools/demo` log exported to CSV (called by tools/demo-report).

Figures per link over the cycles after the demo's last live change (its configuration
generation) and a settle time: position links by measured piston position against the swim
reference, spring links by measured load-cell force against the spring reference; the rod force's
peak over its RMS; the valve's RMS step. Measured values, so the sensors' noise is in them.
"""
import csv
import math
import sys
import tomllib

LOGDIR, OUT, SETTLE_S, CSVS, PERIOD_S = sys.argv[1], sys.argv[2], float(sys.argv[3]), sys.argv[4:], 1 / 400

rows = []
for path in CSVS:
    with open(path) as f:
        rows += list(csv.DictReader(f))
if not rows:
    sys.exit(f"tools/demo-report: {LOGDIR} has no cycles")
cycles = [int(r["cycle"]) for r in rows]


def not_logged(cs):
    """Cycles between the first and the last of `cs` (in order) that are not in it."""
    return cs[-1] - cs[0] + 1 - len(cs) if cs else 0


if any(b <= a for a, b in zip(cycles, cycles[1:])):
    sys.exit(f"tools/demo-report: the cycles in {LOGDIR} are out of order")
# cycles finlog missed (counted in its stop line; a lock-step daemon waits for a logger that
# trails, src/ipc/progress.rs, so none are expected, and a real-time one never waits): the
# figures are over the cycles logged, and the page says how many were not
missing = not_logged(cycles)
gen = [int(r["generation"]) for r in rows]
last_change = max(i for i in range(len(rows)) if gen[i] == gen[-1] and (i == 0 or gen[i - 1] != gen[i]))
start = cycles[last_change] + int(SETTLE_S / PERIOD_S)
window = [r for r in rows if int(r["cycle"]) >= start]
wcycles = [int(r["cycle"]) for r in window]
wmissing = not_logged(wcycles)
if len(window) < 400:
    sys.exit(f"tools/demo-report: only {len(window)} cycles after the last change and {SETTLE_S} s; "
             "run the demo longer (--duration)")

# the position loop the shipped example configures per link (the log carries the force controller)
with open("systemd/finforced.toml", "rb") as f:
    POSITION_HZ = [l.get("position_hz", 0.0) for l in tomllib.load(f)["link"]]

lines = ["# The demo, from its own log", "",
         "Written by `tools/demo-report` (rerun it to regenerate this page): `tools/demo` as shipped (the example "
         "configuration, tuned live by the demo: swim amplitudes 2, 3, 0, 4 deg, link 3 at Ks 60 kN/m), its MCAP "
         f"log exported with `finlog export`, figures over the {len(window)} cycles logged ({len(window) * PERIOD_S:.1f} s; "
         f"{wmissing} of the window's cycles not in the log) "
         f"from {SETTLE_S:.0f} s after the demo's last live change (configuration generation {gen[-1]}). Measured "
         "values: the load cell's 1 N and the DVRT's 5 um noise are in the errors. Goals from docs/control.md: "
         "position RMS error <= 3 % of the swing and rod-force peak/RMS <= 2, spring <= 1 %. "
         f"Log: `{LOGDIR}`.", "",
         "| link | mode | controller | RMS error | RMS reference | error % | goal | met | rod force peak/RMS | RMS du |",
         "|---|---|---|---|---|---|---|---|---|---|"]
for n in range(4):
    p = f"links.{n}."
    mode = window[-1][p + "mode_name"]
    ctrl = window[-1][p + "controller_name"]
    if mode == "position":
        hz = POSITION_HZ[n]
        ctrl = f"loop over arc, {hz:g} Hz" if hz > 0 else "PID"

    ref = [float(r[p + "reference"]) for r in window]
    force = [float(r[p + "force_n"]) for r in window]
    u = [float(r[p + "u"]) for r in window]
    if mode == "position":
        meas = [float(r[p + "position_m"]) for r in window]
        k, unit, goal = 1e3, "mm", "<= 3 %, peak/RMS <= 2"
    else:
        meas = force
        k, unit, goal = 1.0, "N", "<= 1 %"
    rms = lambda v: math.sqrt(sum(x * x for x in v) / len(v))
    e = rms([a - b for a, b in zip(ref, meas)])
    r = rms(ref)
    pct = 100 * e / r if r > 1e-9 else None
    peak = max(abs(x) for x in force) / max(rms(force), 1e-9)
    # the valve's step per cycle, between consecutive cycles only
    du = rms([b - a for a, b, c0, c1 in zip(u, u[1:], wcycles, wcycles[1:]) if c1 == c0 + 1])
    if mode == "off":
        met = "-"
    elif pct is None:
        met = "**no**"
    elif mode == "position":
        met = "yes" if pct <= 3 and peak <= 2 else "**no**"
    else:
        met = "yes" if pct <= 1 else "**no**"
    ptxt = "-" if pct is None else f"{pct:.2f}"
    lines.append(f"| {n + 1} | {mode} | {ctrl} | {e * k:.3f} {unit} | {r * k:.3f} {unit} | {ptxt} | {goal} | {met} | "
                 f"{peak:.2f} | {du:.4f} |")
faults = sorted({(n + 1, r[f"links.{n}.fault_name"]) for r in rows for n in range(4)
                 if r[f"links.{n}.fault_name"] not in ("", "none")})
lines += ["", f"Cycles in the log: {len(rows)} of {cycles[-1] - cycles[0] + 1} ({missing} missed by finlog); "
          "faults latched during the run: "
          + (", ".join(f"link {n} {f}" for n, f in faults) if faults else "none") + ".", ""]
with open(OUT, "w") as f:
    f.write("\n".join(lines))
