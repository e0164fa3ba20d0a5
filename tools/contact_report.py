"""Writes docs/contact.md from `finsim contact --json` (called by tools/contact-report)."""
import json
import math
import pathlib
import subprocess
import sys
import tomllib
from concurrent.futures import ThreadPoolExecutor

FINSIM, OUT, TMP = sys.argv[1:4]
EXAMPLE = "systemd/finforced.toml"
PERIOD_MS = 2.5
ONSETS = 6            # rod steps per run, spread over the swim's phase
HOUR_S = 3600.0
_plant = tomllib.loads(subprocess.run([FINSIM, "plant", "vcuuv"], check=True, capture_output=True,
                                      text=True).stdout)
_cfg = tomllib.loads(pathlib.Path(EXAMPLE).read_text())


FORCE_LIMIT_N = [2000.0, 2000.0, 450.0, 2000.0]


def config(name, freq=1.0, scale=None, reflex=None, spring3=None):
    """The example configuration with every link in position mode on its wave (link 3, whose
    amplitude is 0 there, holds its centre) at swim frequency `freq`, estimates scaled by (Be, Kt)."""
    path = pathlib.Path(TMP, f"{name}.toml")
    head = pathlib.Path(EXAMPLE).read_text().split("[[link]]")[0]
    out = []
    for line in head.splitlines():
        if line.strip().startswith("freq_hz") and "[swim]" in "\n".join(out[-12:]):
            line = f"freq_hz = {freq!r}"
        out.append(line)
        if reflex and line.strip() == "[contact]":
            out.append(f'reflex = ["{reflex}", "{reflex}", "{reflex}", "{reflex}"]')
    for n in range(4):
        if n == 2 and spring3:
            out += ["[[link]]", 'mode = "spring"', 'controller = "arc"', f"ks_n_per_m = {spring3!r}",
                    f"force_limit_n = {FORCE_LIMIT_N[n]!r}"]
        else:
            out += ["[[link]]", 'mode = "position"', "position_hz = 3.0", f"force_limit_n = {FORCE_LIMIT_N[n]!r}"]
        if scale:
            be, kt = scale
            l = _plant["links"][n]
            out.append(f"estimates = {{ area_m2 = {l['area_m2']!r}, kt = {l['valve']['kt'] * kt!r}, "
                       f"ps_pa = {_plant['hpu']['setpoint_pa']!r}, volume_m3 = {l['volume_m3']!r}, "
                       f"bulk_modulus_pa = {l['bulk_modulus_pa'] * be!r} }}")
    path.write_text("\n".join(out) + "\n")
    return str(path)


def contact(cfg, *args):
    out = subprocess.run([FINSIM, "contact", "--config", cfg, "--json", *map(str, args)],
                         check=True, capture_output=True, text=True).stdout
    return json.loads(out)


def steps(link, force, freq):
    """`ONSETS` rod steps of `force` on `link`, 0.5 s each, 1.5 s apart plus a sixth of a swim period."""
    args, t = [], 10.0
    for i in range(ONSETS):
        sign = 1 if i % 2 == 0 else -1
        args += ["--contact", f"pulse:link={link},force={sign * force},at={t:.4f},for=0.5"]
        t += 1.5 + 1.0 / (freq * ONSETS)
    return args + ["--duration", f"{t + 1:.3f}"]


def delays(run):
    return [f["delay_cycles"] for f in run["findings"]]


def fmt_delays(ds):
    found = [d for d in ds if d is not None]
    missed = len(ds) - len(found)
    if not found:
        return "not found"
    s = f"{max(found)} ({max(found) * PERIOD_MS:.1f} ms)"
    return s + (f", {missed} of {len(ds)} not found" if missed else "")


cfg1, cfg2 = config("swim-1hz", 1.0), config("swim-2hz", 2.0)
lines = ["# Contact: what the tail feels", "",
         "Written by `tools/contact-report` from `finsim contact --json` (docs/guide.md): the daemon's own tail "
         "controller and its contact detection (`src/control/contact.rs`) against the `vcuuv` plant with its "
         "sensor noise (load cells 1 N rms, DVRTs 5 um rms), swimming the example configuration's wave "
         "(`systemd/finforced.toml`, amplitudes 4 / 6 / 0 / 12 deg) with every link in position mode over `arc` "
         "(3 Hz; link 3, whose amplitude is 0, holds its centre; the example's link 3 spring is past its soft "
         "limit and in its end stops for a fifth of the time, where the detector does not look), with "
         "contacts in the tail's way (`--contact`, `src/model/contact.rs`). The contacts are the plant's truth; "
         "the daemon sees only its load cells and DVRTs.", "",
         "## How it is estimated", "",
         "Each link's external force at its rod is the whole-chain observer's load state when that state is taken "
         "as a force along the rod (the chain `M(theta) theta'' + c = D (F - B v + F_ext)`, Table 2.3): what the "
         "measured rod forces and the chain's masses, levers and drag do not explain. No hydraulic estimate "
         "enters it, so a wrong bulk modulus or valve gain does not move it. A contact is declared when a link's "
         "estimate stands beyond its threshold (`[contact] threshold_n`, N at the rod) for `cycles` consecutive "
         "cycles (default 1), on the link furthest beyond its threshold; nothing is declared in the first second "
         "of whole readings, or within 0.1 s of a rod at its end stop (a stop's impact is too fast for one "
         "sample a period) or of a skipped period.", ""]

# 1. false alarms
hour = {}
SPRING3 = 100000.0
conds = [("1 Hz, nominal estimates", 1.0, None), ("2 Hz, nominal estimates", 2.0, None),
         ("1 Hz, estimates Be -50 %, Kt -30 %", 1.0, (0.5, 0.7)),
         ("2 Hz, estimates Be -50 %, Kt -30 %", 2.0, (0.5, 0.7))]


def hour(c):
    label, freq, scale = c
    tag = f"{freq:g}hz-{'off' if scale else 'nominal'}"
    base = config(f"hour-{tag}", freq, scale)
    spring = config(f"hour-{tag}-spring", freq, scale, spring3=SPRING3)
    return contact(base, "--duration", HOUR_S, "--seed", 7, "--reset-at", "600",
                   "--reload", f"{spring}@1200", "--reload", f"{base}@1800",
                   "--estop-at", "2400", "--reset-at", "2401")


with ThreadPoolExecutor(2) as ex:
    runs = list(ex.map(hour, conds))
lines += ["## No false alarm over an hour of swimming", "",
          f"Each row is one hour (`finsim contact --config CFG --duration {HOUR_S:.0f} --seed 7 --reset-at 600 "
          "--reload SPRING@1200 --reload CFG@1800 --estop-at 2400 --reset-at 2401`): the swim from rest, a reset at "
          f"10 min, at 20 min link 3 changed live from holding position to an `arc` spring of {SPRING3 / 1e3:g} kN/m "
          "and back at 30 min, an e-stop at 40 min (the tail coasts to rest, valves neutral) and the reset 1 s "
          "after it (the swim ramps in again). Largest |estimate| and RMS with nothing touching, per link, N at the "
          "rod; false alarms counted in cycles.", "",
          "| case | link 1 peak / RMS | link 2 | link 3 | link 4 | false alarms |", "|---|---|---|---|---|---|"]
for (label, _, _), r in zip(conds, runs):
    cells = [f"{l['peak_n']:.1f} / {l['rms_n']:.1f}" for l in r["links"]]
    fa = sum(l["false_alarms"] for l in r["links"])
    lines.append(f"| {label} | " + " | ".join(cells) + f" | {fa} |")
peak = [max(r["links"][n]["peak_n"] for r in runs) for n in range(4)]
rule = [5 * math.ceil(1.5 * p / 5) for p in peak]
defaults = contact(cfg1, "--duration", "0.01")["thresholds_n"]
lines += ["", "Largest over the four hours: " + " / ".join(f"{p:.1f}" for p in peak) + " N on links 1-4. The "
          "default thresholds are 1.5 times these, rounded up to 5 N: "
          + " / ".join(f"{r}" for r in rule) + " N by this run; "
          + ("the defaults are the same." if [float(r) for r in rule] == defaults else
             "**the defaults differ: " + " / ".join(f"{d:g}" for d in defaults) + " N.**"), ""]

# 2. detection of rod steps
lines += ["## A force step at the rod", "",
          f"Per cell, {ONSETS} steps of the force (alternating sign, 0.5 s each, at six phases of the swim) on that "
          "link's rod while the tail swims; the slowest finding in cycles after the step began (2.5 ms each), and "
          "how many were not found while they lasted. The goal is 50 N within 4 cycles.", "",
          "| link | 50 N at 1 Hz | 50 N at 2 Hz | found on | smallest found within 4 cycles at 1 Hz |",
          "|---|---|---|---|---|"]
forces = [25, 50, 100, 200, 400, 800, 1600, 3200]


def smallest(link):
    for f in forces:
        ds = delays(contact(cfg1, *steps(link, f, 1.0)))
        if all(d is not None and d <= 4 for d in ds):
            return f
    return None


with ThreadPoolExecutor(2) as ex:
    small = list(ex.map(smallest, range(1, 5)))
for link in range(1, 5):
    r1 = contact(cfg1, *steps(link, 50, 1.0))
    r2 = contact(cfg2, *steps(link, 50, 2.0))
    on = sorted({f["found_link"] for f in r1["findings"] + r2["findings"] if f["found_link"]})
    s = small[link - 1]
    lines.append(f"| {link} | {fmt_delays(delays(r1))} | {fmt_delays(delays(r2))} | "
                 f"{', '.join(map(str, on)) or '-'} | {f'{s} N' if s else f'none up to {forces[-1]} N'} |")
lines += ["",
          "**Why the goal is missed.** A force `F` on a rod whose load is the effective mass `m` moves it "
          "`F t^2 / 2m` in a time `t`, and the DVRT must see that beside its 5 um of noise. In 10 ms a 50 N step "
          "moves link 1's rod (2200 kg effective, Table 2.4 through its crank) 1.1 um, link 2's (570 kg) 4.4 um, "
          "link 3's (342 kg) 7.3 um and link 4's (48 kg) 52 um. The load cell does not see it sooner: it reads "
          "the rod's force, which the external force changes only as the rod moves against the oil column. So the "
          "estimate of a step rises over several cycles, fastest on link 4, and the thresholds must stand above "
          "what the swim itself makes of the estimate (the table above: most at 2 Hz with the spring changed "
          "live, where the rods move fastest and the load cells' force changes within a period most). On links 2 "
          "and 3 a 50 N step is below the threshold the swim needs; on link 4 it is found one or two cycles late; "
          "a faster finding needs a quieter position sensor (or an accelerometer on the link), not a faster "
          "filter, whose noise would cross the threshold while the tail swims.", ""]

# 3. the reflex
LEVER_M = [0.29, 0.28, 0.26, 0.39]     # each link's length (Table 2.3): the obstacle at its end
CRANK_M = [l["crank_m"] for l in _plant["links"]]
ANGLE_DEG = [3.0, 5.0, -2.0, 10.0]     # inside each link's swing (amplitudes 4 / 6 / 0 / 12 deg)
cfg_report = config("swim-1hz-report", 1.0, reflex="report")
thr_rod = contact(cfg1, "--duration", "0.01")["thresholds_n"]


def obstacle(link, k):
    return (f"obstacle:link={link},angle={ANGLE_DEG[link - 1]:g},lever={LEVER_M[link - 1]:g},"
            f"stiffness={k:g},damping=50,at=8,for=2")


rows = []
for link in range(1, 5):
    for k, what in [(20, "hand, 20 N/mm"), (1000, "wall, 1000 N/mm")]:
        spec = obstacle(link, k)
        a = contact(cfg_report, "--contact", spec, "--duration", 12)["findings"][0]
        b = contact(cfg1, "--contact", spec, "--duration", 12)["findings"][0]
        at_point = thr_rod[link - 1] * CRANK_M[link - 1] / LEVER_M[link - 1]
        rows.append((link, what, spec, a, b, at_point))
lines += ["## The reflex: giving way", "",
          "Each row is an obstacle at the end of a link, inside its swing (`--contact obstacle:link=N,angle=A,"
          f"lever=L,stiffness=K,damping=50,at=8,for=2`, angles {' / '.join(f'{a:g}' for a in ANGLE_DEG)} deg), the "
          "tail swimming into it at 1 Hz for 2 s: without a reflex (`[contact] reflex = \"report\"`: position mode "
          "pushes on) and with the default (`give`: the link becomes a 2 kN/m spring around where it is, its force "
          "within its threshold, the others hold where they are). The force is the obstacle's on the tail at its "
          f"point (truth): the largest, the largest from {100} ms after the first touch, and its impulse. The goal "
          "is a peak within 1.5 times the threshold; the threshold is a force at the rod, so the column gives it "
          "at the obstacle's point (times crank over lever).", "",
          "| link | obstacle | found on, cycles | peak N: no reflex / give | from 0.1 s: no reflex / give | "
          "impulse N s: no reflex / give | 1.5 x threshold at the point, N | met |",
          "|---|---|---|---|---|---|---|---|"]
for link, what, spec, a, b, at_point in rows:
    found = f"{b['found_link']}, {b['delay_cycles']}" if b["delay_cycles"] is not None else "not found"
    met = "yes" if b["peak_force_n"] <= 1.5 * at_point else f"no, {b['peak_force_n'] / (1.5 * at_point):.0f} x"
    lines.append(f"| {link} | {what} | {found} | {a['peak_force_n']:.0f} / {b['peak_force_n']:.0f} | "
                 f"{a['peak_late_n']:.0f} / {b['peak_late_n']:.0f} | {a['impulse_n_s']:.2f} / {b['impulse_n_s']:.2f} | "
                 f"{1.5 * at_point:.1f} | {met} |")
lines += ["",
          "**Why the peak is the impact's.** The largest force comes in the first cycles of the touch, when the "
          "link's momentum meets the obstacle: it is `v sqrt(k m)` for the point's speed `v` and the link's mass "
          "`m` seen at the point, whatever the valve does, because the oil column and the link's inertia take "
          "longer than the touch to react. The reflex acts on what follows: the push after the impact and its "
          "impulse. A peak within 1.5 times the threshold needs the tail slower near people, or softer than position "
          "mode before the touch (a spring on the wave), not a faster reflex.", ""]

# 4. one contact, plotted
import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt
import csv as _csv
csv_path = pathlib.Path(TMP, "hand.csv")
contact(cfg1, "--contact", obstacle(4, 20), "--duration", 10, "--csv", str(csv_path))
rows_t = [r for r in _csv.DictReader(open(csv_path)) if 7.8 <= float(r["t_s"]) <= 9.2]
t = [float(r["t_s"]) for r in rows_t]
fig, ax = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
ax[0].plot(t, [float(r["contact_n"]) for r in rows_t], label="obstacle's force at the fin (truth)")
ax[0].set_ylabel("N")
ax[0].legend(loc="upper right")
ax[1].plot(t, [float(r["estimate_n_4"]) for r in rows_t], label="link 4 estimate at the rod")
for sign in (1, -1):
    ax[1].axhline(sign * thr_rod[3], color="r", ls="--", lw=0.8)
ax[1].plot(t, [30 * float(r["latched_4"]) for r in rows_t], color="k", lw=0.8, label="latched (x30)")
ax[1].set_ylabel("N")
ax[1].legend(loc="upper right")
ax[2].plot(t, [float(r["u_4"]) for r in rows_t], label="link 4 valve command")
ax[2].set_ylabel("fraction")
ax[2].set_xlabel("t, s")
ax[2].legend(loc="upper right")
fig.tight_layout()
img = pathlib.Path(OUT).parent / "img" / "contact-hand.png"
img.parent.mkdir(exist_ok=True)
fig.savefig(img, dpi=90)
lines += ["## One contact", "",
          f"The link 4 hand of the table above with the reflex (`finsim contact --contact {obstacle(4, 20)} --csv "
          "FILE`): the obstacle's force, link 4's estimate against its threshold (dashed) and the latch, and its "
          "valve command.", "", "![a hand on the fin](img/contact-hand.png)", ""]

pathlib.Path(OUT).write_text("\n".join(lines) + "\n")
