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


def config(name, freq=1.0, scale=None):
    """The example configuration with every link in position mode on its wave (link 3, whose
    amplitude is 0 there, holds its centre) at swim frequency `freq`, estimates scaled by (Be, Kt)."""
    path = pathlib.Path(TMP, f"{name}.toml")
    head = pathlib.Path(EXAMPLE).read_text().split("[[link]]")[0]
    out = []
    for line in head.splitlines():
        if line.strip().startswith("freq_hz") and "[swim]" in "\n".join(out[-12:]):
            line = f"freq_hz = {freq!r}"
        out.append(line)
    for n in range(4):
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
         "of whole readings or within 0.1 s of a rod at its end stop (a stop's impact is too fast for one sample "
         "a period).", ""]

# 1. false alarms
hour = {}
conds = [("1 Hz, nominal estimates", cfg1), ("2 Hz, nominal estimates", cfg2),
         ("1 Hz, estimates Be -50 %, Kt -30 %", config("swim-1hz-off", 1.0, (0.5, 0.7))),
         ("2 Hz, estimates Be -50 %, Kt -30 %", config("swim-2hz-off", 2.0, (0.5, 0.7)))]
script = ["--reset-at", "1200", "--estop-at", "2400", "--reset-at", "2401"]
with ThreadPoolExecutor(2) as ex:
    runs = list(ex.map(lambda c: contact(c[1], "--duration", HOUR_S, "--seed", 7, *script), conds))
lines += ["## No false alarm over an hour of swimming", "",
          f"Each row is one hour (`finsim contact --config CFG --duration {HOUR_S:.0f} --seed 7 {' '.join(script)}`): "
          "the swim from rest, a reset at 20 min, an e-stop at 40 min (the tail coasts to rest, valves neutral) "
          "and the reset 1 s after it (the swim ramps in again). Largest |estimate| and RMS with nothing touching, "
          "per link, N at the rod; false alarms counted in cycles.", "",
          "| case | link 1 peak / RMS | link 2 | link 3 | link 4 | false alarms |", "|---|---|---|---|---|---|"]
for (label, _), r in zip(conds, runs):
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
          "**Why the heavy links miss.** A force `F` on a rod whose load is the effective mass `m` moves it "
          "`F t^2 / 2m` in a time `t`, and the DVRT must see that beside its 5 um of noise. In 10 ms a 50 N step "
          "moves link 1's rod (2200 kg effective, Table 2.4 through its crank) 1.1 um, link 2's (570 kg) 4.4 um, "
          "link 3's (342 kg) 7.3 um and link 4's (48 kg) 52 um. The load cell does not see it sooner: it reads "
          "the rod's force, which the external force changes only as the rod moves against the oil column. So "
          "50 N in 4 cycles is met on link 4 and out of reach of these sensors on links 1-3; a faster finding "
          "there needs a quieter position sensor (or an accelerometer on the link), not a faster filter, whose "
          "noise would then cross the threshold while the tail swims.", ""]

# 3. a hand on the fin
hand = "obstacle:link=4,angle=12,lever=0.39,stiffness=20,damping=50,at=8,for=2"
r = contact(cfg1, "--contact", hand, "--duration", 12)
f = r["findings"][0]
lines += ["## A hand on the fin", "",
          f"`finsim contact --config CFG --contact {hand}`: a 20 N/mm obstacle at the fin's lever (0.39 m "
          "from link 4's pivot) where the fin reaches at 12 deg of link 4 with the links before it straight, "
          "from 8 s for 2 s; the tail swims the example's 1 Hz wave into it.", "",
          "| touched at | found, cycles after the first sample that touched | found on | peak contact force (no reflex) |", "|---|---|---|---|",
          f"| {f['touched_s']:.3f} s | " + (f"{f['delay_cycles']}" if f["delay_cycles"] is not None else "not found")
          + f" | {f['found_link'] or '-'} | {f['peak_force_n']:.0f} N |", "",
          "The reflex that would give way on it is not built yet, so the peak is the position loop's push.", ""]

pathlib.Path(OUT).write_text("\n".join(lines) + "\n")
