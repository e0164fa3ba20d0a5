"""Writes docs/efficiency.md from `finsim sweep`'s CSV (called by tools/efficiency-report)."""
import csv
import math
import sys

CSV, OUT, TAIL = sys.argv[1:4]
rows = list(csv.DictReader(open(CSV)))
for r in rows:
    for k, v in r.items():
        r[k] = v == "true" if k == "stable" else float(v)
ks = sorted({r["ks_n_per_m"] for r in rows})
freqs = sorted({r["freq_hz"] for r in rows})
f_h = rows[0]["hydraulic_resonance_hz"]
stable = [r for r in rows if r["stable"]]
best = max(stable, key=lambda r: r["efficiency"])
most_power = max(stable, key=lambda r: r["mean_mech_w"])


def at(k, f):
    return next(r for r in rows if r["ks_n_per_m"] == k and r["freq_hz"] == f)


lines = [
    "# Swimming efficiency: link 3's virtual spring over stiffness and frequency",
    "",
    "Written by `tools/efficiency-report` from one command (docs/guide.md, `finsim sweep`):",
    "",
    "    finsim sweep --link 3 --ks 2000:100000:12 --freq 0.25:3:12 --controller arc --out DIR",
    "",
    f"{len(rows)} points ({len(ks)} stiffnesses x {len(freqs)} frequencies, both spaced geometrically), each the "
    "closed loop `finsim run` runs (the daemon's own per-link code on the `vcuuv` plant with its noise, "
    "overlap and spool dynamics, the other links holding still): link 3 a virtual spring `F = -Ks (x - x0(t))` "
    "whose rest position swings 4.14 mm at the frequency, `arc` controlling its force. The figures are the "
    "daemon's live power figures (`CycleState.links[n].power`, `src/control/power.rs`), averaged over 4 whole "
    "periods of the rest position after 5 s: what finctl attach and finlog show on the vehicle.",
    "",
    "![heat maps](img/efficiency-link3.png)",
    "",
    "The maps: tracking error (RMS force error over RMS reference), mean mechanical power into the fin "
    "(`F v`: load-cell force times the observer's rod velocity), net work per cycle, and efficiency (net "
    "mechanical work out over hydraulic energy drawn, `Ps |q|` from the valve model). The white curve is "
    f"the spring's resonance with the load, `f = sqrt(Ks / meff) / 2 pi`; link 3's hydraulic resonance on "
    f"the same mass, {f_h:.1f} Hz, is above the maps.",
    "",
    "## What the maps say",
    "",
    f"- **Power follows the resonance.** The most mechanical power, {most_power['mean_mech_w']:.1f} W "
    f"({most_power['work_per_cycle_j']:.2f} J a cycle), goes in at Ks {most_power['ks_n_per_m'] / 1e3:.0f} kN/m and "
    f"{most_power['freq_hz']:.2f} Hz, where the spring's resonance is {most_power['spring_resonance_hz']:.2f} Hz. "
    "Along the white curve the spring and the fin's effective mass swing together and a small rest-position "
    "motion moves the fin far; away from it the fin barely follows (below) or the spring fights its inertia "
    "(above).",
    f"- **Efficiency peaks there too, and stays low.** The best point is {100 * best['efficiency']:.1f} % at Ks "
    f"{best['ks_n_per_m'] / 1e3:.0f} kN/m and {best['freq_hz']:.2f} Hz ({best['mean_mech_w']:.2f} W into the fin of "
    f"{best['mean_hydraulic_w']:.1f} W drawn). A valve-controlled actuator throttles most of what it draws: "
    "the supply is at full pressure while the load pressure is a small part of it, so `Ps |q|` is mostly lost in "
    "the valve whatever the spring. Off resonance it is a few percent or less.",
    "- **Tracking is what limits the choice.** The spring is held within a few percent over most of the map, "
    "but not at the lowest frequencies (the forces are tens of newtons and the seal friction at each reversal "
    "dominates) nor on the resonance at the stiffest springs, where the fin's motion is largest and the "
    "force swings fastest.",
    "",
    "## Choosing a tail stiffness",
    "",
    "For a swim frequency `f`, the spring that puts the most power into the fin for the least motion of its rest "
    "position is the one resonant there, `Ks = meff (2 pi f)^2`; the table gives, per frequency, the stiffness of "
    "the grid that did best and what it cost. A stiffer spring than that moves the fin less (the tail is driven "
    "below its resonance); a softer one lets the fin lag and absorbs energy each cycle. Where the tracking "
    "error of the resonant spring is large, the next stiffer grid point holds the spring better at some loss of "
    "power.",
    "",
    "| frequency Hz | best Ks kN/m | its resonance Hz | efficiency % | mech W | hydraulic W | work J/cycle | tracking % |",
    "|---|---|---|---|---|---|---|---|",
]
for f in freqs:
    cand = [r for r in stable if r["freq_hz"] == f]
    if not cand:
        lines.append(f"| {f:.2f} | none stable | | | | | | |")
        continue
    b = max(cand, key=lambda r: r["efficiency"])
    lines.append(
        f"| {f:.2f} | {b['ks_n_per_m'] / 1e3:.1f} | {b['spring_resonance_hz']:.2f} | {100 * b['efficiency']:.2f} | "
        f"{b['mean_mech_w']:.3f} | {b['mean_hydraulic_w']:.2f} | {b['work_per_cycle_j']:.3f} | "
        f"{b['rms_error_pct']:.2f} |"
    )
unstable = [r for r in rows if not r["stable"]]
ratios = sorted(max((r for r in stable if r["freq_hz"] == f), key=lambda r: r["efficiency"])["spring_resonance_hz"] / f
                for f in freqs if any(r["freq_hz"] == f for r in stable))
med = ratios[len(ratios) // 2]
lines += [
    "",
    f"The most efficient grid stiffness puts the spring's resonance at a median {med:.2f} times the frequency "
    f"(from {ratios[0]:.2f} to {ratios[-1]:.2f}): a little stiffer than resonant."
    + (f" At {freqs[-1]:.2f} Hz no spring of the grid is resonant (the stiffest resonates at "
       f"{max(r['spring_resonance_hz'] for r in rows):.2f} Hz) and every point is inefficient."
       if max(r["spring_resonance_hz"] for r in rows) < freqs[-1] else ""),
]
# the whole tail: every link a spring on the swim wave, against position mode on the same wave
tail = list(csv.DictReader(open(TAIL)))
for r in tail:
    for k, v in r.items():
        if k == "stable":
            r[k] = v == "true"
        elif k not in ("mode", "rule"):
            r[k] = float(v) if v != "" else None
N = 4
tail_freqs = sorted({r["freq_hz"] for r in tail})
tail_factors = sorted({r["factor"] for r in tail if r["mode"] == "spring"})


def worst(r, key):
    return max(r[f"{key}{n}_pct"] for n in range(1, N + 1))


def mean(r, key):
    return sum(r[f"{key}{n}_pct"] for n in range(1, N + 1)) / N


lines += [
    "",
    "## The whole tail as springs",
    "",
    "Written from a second command:",
    "",
    f"    finsim sweep --tail --factor {tail_factors[0]:g}:{tail_factors[-1]:g}:{len(tail_factors)} "
    f"--freq {tail_freqs[0]:g}:{tail_freqs[-1]:g}:{len(tail_freqs)} --out DIR",
    "",
    "Each point is a finforced configuration (`finsim tail` writes the same one) run by `finsim config`: the "
    "example's swim wave (amplitudes 4, 6, 8 and 12 degrees, 45 degrees of lag a link) at the frequency, and every "
    "link an `arc` spring whose rest point rides the wave (`x0 = \"swim\"`), the whole-chain observer giving each "
    "its neighbours' forces. Link `n` is at the factor times its resonant stiffness `meff_n (2 pi f)^2`, or at the "
    "softest spring predicted to keep its rod within the soft limit beside the others where that is stiffer "
    "(`finsim tail --rule within`, the default: every spring free on the chain's piston-space mass matrix, so a "
    "low factor still stiffens the light aft links, whose wave is the largest), held to "
    "`safety.ks_max_n_per_m`, 100 kN/m (the root link's resonant stiffness passes it above about 1.1 Hz). "
    "Beside each frequency, the same wave swum by all four links "
    "in position mode (their loop over `arc`, 3 Hz). Figures over 4 periods after 5 s; power is the daemon's "
    "own, summed over the four links. The wave error is how far a link's rod strays from its wave (RMS, % of the "
    "wave's RMS): 100 % is a link that does not move.",
    "",
    "![whole-tail maps](img/efficiency-tail.png)",
    "",
    "The spring tail nearest the wave at each frequency is the one whose four links stray least on average "
    "(the mean of their wave errors).",
    "",
    "| frequency Hz | position: hydraulic W | mech W | mean / worst wave error % | nearest spring tail: factor | "
    "mean / worst wave error % | hydraulic W | mech W | worst force error % |",
    "|---|---|---|---|---|---|---|---|---|",
]
for f in tail_freqs:
    pos = next(r for r in tail if r["mode"] == "position" and r["freq_hz"] == f)
    springs = [r for r in tail if r["mode"] == "spring" and r["freq_hz"] == f and r["stable"]]
    near = min(springs, key=lambda r: mean(r, "wave"))
    lines.append(
        f"| {f:.2f} | {pos['hydraulic_w']:.1f} | {pos['mech_w']:.2f} | {mean(pos, 'wave'):.1f} / "
        f"{worst(pos, 'wave'):.1f} | {near['factor']:.2f} | {mean(near, 'wave'):.0f} / {worst(near, 'wave'):.0f} | "
        f"{near['hydraulic_w']:.1f} | {near['mech_w']:.2f} | {worst(near, 'err'):.1f} |"
    )
best_wave = min((r for r in tail if r["mode"] == "spring" and r["stable"]), key=lambda r: mean(r, "wave"))
pos_ok = [r for r in tail if r["mode"] == "position" and worst(r, "wave") < 20]
spring_rows = [r for r in tail if r["mode"] == "spring" and r["stable"]]
cheaper = [r for r in spring_rows
           if r["hydraulic_w"] < next(p for p in tail if p["mode"] == "position" and p["freq_hz"] == r["freq_hz"])[
               "hydraulic_w"]]
tracked = [r for r in spring_rows if worst(r, "err") <= 1.0]
swims = [r for r in spring_rows if worst(r, "wave") < 20]
lines += [
    "",
    ("**The answer: no spring tail of this rule swims the wave.** " if not swims else
     f"**{len(swims)} spring tails swim the wave within 20 % on every link.** ") +
    "Position mode follows it within "
    f"{max(worst(r, 'wave') for r in pos_ok):.0f} % up to {max(r['freq_hz'] for r in pos_ok):.2f} Hz. The spring "
    f"tail nearest the wave anywhere on the grid strays {mean(best_wave, 'wave'):.0f} % on average and "
    f"{worst(best_wave, 'wave'):.0f} % on its worst link (factor {best_wave['factor']:.2f} at "
    f"{best_wave['freq_hz']:.2f} Hz). {len(tracked)} of the {len(spring_rows)} spring tails keep every link's "
    "force within 1 % of its reference (the whole-tail table of docs/control.md judges the goal, with its 1 N "
    "floor, at the rule's factor); the others' force errors are mostly a few percent, so the motion below is "
    "the springs', not a failure to hold them. It is not the wave: a spring near its resonance "
    "with its load swings its rod past its rest point (the aft links two to four times the wave), a soft one "
    "lags it, and each link's motion pushes its neighbours through the chain. "
    f"{len(cheaper)} of the spring tails draw less hydraulic power than position mode at their frequency, each "
    f"straying at least {min((mean(r, 'wave') for r in cheaper), default=float('nan')):.0f} % from the wave on "
    "average: where a spring tail is cheaper it swims another motion, so the cost at equal motion needs the "
    "springs' rest points planned for the motion they give (the inverse of this map), not the wave itself.",
]
lines += [
    "",
    "## What the figures neglect",
    "",
    "The hydraulic power is estimated from the command through the valve model with the link's estimates, as "
    "the daemon does it live: it neglects the spool's lag behind its command, leakage across the spool at null "
    "and across the piston, the return line's pressure, line losses and the HPU's own pump and motor "
    "efficiency. The plant's water is an added mass (twice the fin's) and a linear drag on each link, not a "
    "propulsion model: the efficiency here is the actuator's conversion of hydraulic energy into work against "
    "that drag, not a propulsive efficiency. `tests/power.rs` checks the live figures against the plant's "
    "truth (within 1 % here) and the plant's own energy balance.",
    "",
    f"Unstable points: {len(unstable)} of {len(rows)}.",
    "",
]
open(OUT, "w").write("\n".join(lines))
