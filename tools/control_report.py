"""Writes docs/control.md from `finsim run --json` (called by tools/control-report)."""
import csv
import json
import math
import pathlib
import platform
import subprocess
import sys

FINSIM, OUT, IMG, TMP = sys.argv[1:5]
KA_DEG_PER_M = [1008.4, 1083.8, 1934.2, 2452.2]  # Table 2.2, as src/model/presets.rs
AREA_RATIO = [4.5, 2.25, 1.0, 0.45]              # A_n / A_3 (Table 2.1's Kt ratios)


def run(*args, plot=None, csv_out=None):
    cmd = [FINSIM, "run", "--json", *args]
    if plot:
        # the report's own image, regenerated (finsim never writes over a file)
        pathlib.Path(IMG, plot).unlink(missing_ok=True)
        cmd += ["--plot", f"{IMG}/{plot}"]
    if csv_out:
        pathlib.Path(csv_out).unlink(missing_ok=True)
        cmd += ["--csv", csv_out]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return json.loads(out)


def arc(*args, **kw):
    return run("--controller", "arc", *args, **kw)


HEAD = ("| case | RMS err % | RMS err N | RMS ref N | goal | met | sat % | RMS du | max du | stable | smooth |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|")
SMOOTH = []  # every row's smoothness verdict, for the summary


def smooth(sat, du_rms, du_max):
    """The smoothness goal: saturation <= 1 % of cycles, RMS valve step <= 0.01, largest <= 0.25."""
    # the step limit of 0.25 is met when reached (arc's own rate limit, up to rounding)
    ok = sat <= 0.01 and du_rms <= 0.01 and du_max <= 0.25 + 1e-9
    SMOOTH.append((ok, du_rms, du_max))
    return "yes" if ok else "**no**"


def row(label, d, goal, met):
    return (f"| {label} | {d['rms_error_pct']:.2f} | {d['rms_error_n']:.2f} | {d['rms_ref_n']:.1f} | {goal} | "
            f"{'yes' if met else '**no**'} | {100 * d['saturation_fraction']:.2f} | {d['u_rms_step']:.4f} | "
            f"{d['u_max_step']:.3f} | {'yes' if d['stable'] else '**no**'} | "
            f"{smooth(d['saturation_fraction'], d['u_rms_step'], d['u_max_step'])} |")


def pct(d, lim):
    return d["stable"] and d["rms_error_pct"] <= lim and d["saturation_fraction"] <= 0.01


lines = ["# The `arc` force controller on the `vcuuv` plant", "",
         "Written by `tools/control-report` (rerun it to regenerate this page and its plots). Every figure is "
         "`finsim run --controller arc --json` with the flags shown, on the `vcuuv` plant (load-cell noise 1 N rms, "
         "DVRT 5 um, 2 % spool overlap, 60 Hz second-order spool, Coulomb seal friction, the coupled chain), metrics "
         "after the settle time (5 s of 20 s), error = true rod force - reference, RMS error over RMS reference. "
         "`sat %` is the share of cycles at the valve limit, `RMS du`/`max du` the valve command's step per cycle "
         "(goals 0.01 and 0.25). Nothing was tuned to a number below; where a goal is missed the row says so. "
         f"Machine: {platform.machine()}, {platform.system()} {platform.release()}, release build.", ""]

# 1. the spring of link 3
lines += ["## Spring, link 3, Ks 20 kN/m, x0 4.14 mm", "", HEAD]
for f in ["1.0", "1.5"]:
    d = arc("--scenario", f"spring-{f}hz", plot=f"arc-spring-{f}hz.png" if f == "1.5" else None)
    lines.append(row(f"`--scenario spring-{f}hz`", d, "<= 0.6 %", pct(d, 0.6)))
for f in ["0.25", "0.5"]:
    d = arc("--scenario", f"spring-{f}hz")
    met = d["stable"] and d["rms_error_n"] <= 1.5
    lines.append(row(f"`--scenario spring-{f}hz` (judged in N)", d, "<= 1.5 N", met))
lines += ["", "![arc, 1.5 Hz spring](img/arc-spring-1.5hz.png)", ""]
# the noise seed's share of the verdict: the table is seed 1
spread = []
for f in ["1.0", "1.5"]:
    e = [arc("--scenario", f"spring-{f}hz", "--seed", str(s))["rms_error_pct"] for s in range(1, 6)]
    spread.append(f"{f} Hz {min(e):.2f}-{max(e):.2f} % (mean {sum(e) / len(e):.2f} %, "
                  f"{sum(x <= 0.6 for x in e)} of 5 within 0.6 %)")
lines += ["The table's runs are noise seed 1. Over seeds 1-5 (`--seed N`): " + ", ".join(spread) +
          ". The load cell's noise alone is about 0.5 % of these references (the noise budget below), so "
          "a verdict at 0.6 % rests on a few hundredths.", ""]
lines += ["The slow springs cross the valve's 2 % overlap slowly at every velocity reversal. The dead-zone "
          "inverse (step 4 of the design note) ramps across the overlap within `eps_dz` of a zero opening, the "
          "width where the feedforward's sign is uncertain: three standard deviations of the Kalman velocity's "
          "steady-state error as valve opening (`A sd(v) / (Kt sqrt(Ps))`, 0.7e-3 of the stroke on link 1 to "
          "4.3e-3 on link 4), at most half the overlap. A wider ramp holds the spool inside the overlap for tens "
          "of milliseconds at each slow reversal, and the error comes in bursts there; a narrower one passes the "
          "velocity noise to the spool as chatter. The inverse follows what the reference plans: position mode "
          "tells `arc` the amplitude of the piston speed its swim wave plans, and below the inverse's noise band "
          "the inverse fades out, to none at a planned hold, where the overlap's hydraulic lock holds the rod "
          "(a held link's small corrections would otherwise cross the overlap on the steep ramp, work the valve "
          "at its edges and reach the moving link through the chain as rod-force spikes). A spring plans "
          "nothing ahead (its flow reversals come from the rod's own motion) and keeps the whole inverse.", ""]

# 2. every link at its own scale: +-8 deg of x0, the force swing scaled with the piston area
lines += ["## Every link, at its own scale (x0 = 8 deg through Ka, Ks scaled with the area), 1.5 Hz", "", HEAD]
own_args = []
for n in [1, 2, 4]:
    amp_mm = 8.0 / KA_DEG_PER_M[n - 1] * 1e3
    ks = 20000.0 * AREA_RATIO[n - 1] * 4.14 / amp_mm
    limit = 450.0 * AREA_RATIO[n - 1]
    args = ["--scenario", "spring-1.5hz", "--link", str(n), "--ks", f"{ks:.0f}", "--x0-amp-mm", f"{amp_mm:.2f}",
            "--force-limit", f"{limit:.0f}"]
    own_args.append(args)
    d = arc(*args)
    lines.append(row(f"`{' '.join(args)}`", d, "<= 1 %", pct(d, 1.0)))
    if n == 1:
        at450 = arc(*args[:-2], "--force-limit", "450")
    if n == 2:
        res2 = arc("--scenario", "spring-1.0hz", *args[2:])
own_off = [arc(*args, "--coupling", "off")["rms_error_pct"] for args in own_args]
lines += ["", "The force limit scales with the area too (link 3's 450 N, the thesis's largest expected load; the "
          "example configuration gives links 1, 2 and 4 2000 N): at link 3's 450 N link 1's spring, whose "
          f"reference peaks above it (RMS {at450['rms_ref_n']:.0f} N), has its valve closed at every crest and "
          f"misses by {at450['rms_error_pct']:.1f} %.", "",
          "A spring and its load have a resonance, `sqrt(Ks / m)`: link 2's row at 1.0 Hz instead of 1.5 "
          f"(`--scenario spring-1.0hz` with its other flags) is {res2['rms_error_pct']:.0f} %, its rod swinging "
          "into the 15 mm end stops because 25.2 kN/m and its 566 kg resonate at 1.06 Hz. finforced names such "
          "a spring (an advisory, the guide's configuration section (docs/guide.md)) when its predicted swing passes the soft "
          "position limit.", "",
          "On link 1 the error has two sources: its hydraulic stiffness (`th2` about 4 MN/m) turns the "
          "observer's velocity noise into force as on link 3, and its seal's 30 N Coulomb force flips at each "
          "velocity reversal. Without the coupling feedforward "
          f"(`--coupling off`, the per-link observers without any coupling) links 1 / 2 / 4 are "
          f"{' / '.join(f'{d:.2f}' for d in own_off)} %.", ""]

# 2b. noise budget: the 1.5 Hz spring with each sensor made quiet (a what-if: the shipped plant is unchanged)
def what_if_plant(force_noise, position_noise, coulomb=None):
    text = subprocess.run([FINSIM, "plant", "vcuuv"], check=True, capture_output=True, text=True).stdout
    out, section = [], ""
    for ln in text.splitlines():
        if ln.startswith("["):
            section = ln.strip()
        if ln.startswith("seal_coulomb_n") and coulomb is not None:
            ln = f"seal_coulomb_n = {coulomb}"
        if ln.startswith("noise_std") and section == "[sensors.force]" and force_noise is not None:
            ln = f"noise_std = {force_noise}"
        if ln.startswith("noise_std") and section == "[sensors.position]" and position_noise is not None:
            ln = f"noise_std = {position_noise}"
        out.append(ln)
    path = f"{TMP}/plant-f{force_noise}-x{position_noise}-c{coulomb}.toml"
    with open(path, "w") as f:
        f.write("\n".join(out) + "\n")
    return path


lines += ["## Noise budget (link 3's springs, and link 4 at its own scale)", "",
          "What the sensors' noise costs: the same runs on the plant with the load cell's noise (1 N rms) or the "
          "DVRT's (5 um rms, its 2 um resolution kept) made 100 and 50 times smaller (`finsim plant vcuuv`, "
          "edited, as `--plant FILE`; the controller is designed from the plant it runs on, so its observer is "
          "redesigned for the quieter sensor). A what-if: the shipped plant is unchanged. The shares are the "
          "quadrature differences from the shipped plant.", "",
          "| case | shipped | load cell quiet | DVRT quiet | both quiet | load cell's share | DVRT's share |",
          "|---|---|---|---|---|---|---|"]
plants = [None, what_if_plant(0.01, None), what_if_plant(None, 1e-7), what_if_plant(0.01, 1e-7)]
LINK4_OWN = ["--scenario", "spring-1.5hz", "--link", "4", "--ks", "11421", "--x0-amp-mm", "3.26", "--force-limit", "202"]
budget = {}
for label, args in [("--scenario spring-1.0hz", ["--scenario", "spring-1.0hz"]),
                    ("--scenario spring-1.5hz", ["--scenario", "spring-1.5hz"]),
                    (" ".join(LINK4_OWN), LINK4_OWN)]:
    ds = [arc(*args, *(["--plant", p] if p else [])) for p in plants]
    budget[label] = ds
    e = [d["rms_error_n"] for d in ds]
    share = lambda q: max(0.0, e[0] ** 2 - q ** 2) ** 0.5
    cells = [f"{d['rms_error_pct']:.2f} % ({d['rms_error_n']:.2f} N)" for d in ds]
    lines.append(f"| `{label}` | {' | '.join(cells)} | {share(e[1]):.2f} N | {share(e[2]):.2f} N |")
l4 = budget[" ".join(LINK4_OWN)]
lines += ["", f"Link 4 at its own scale misses its 1 % ({0.01 * l4[0]['rms_ref_n']:.2f} N of a {l4[0]['rms_ref_n']:.1f} N "
          f"RMS reference, a fifth of the load cell's 1 N of noise) by {l4[0]['rms_error_pct'] - 1.0:.2f} points: with "
          f"both sensors quiet it is still {l4[3]['rms_error_pct']:.2f} %, the model's residual (its seal's friction "
          "at the reversals is a large share of so small a force), so the goal needs both a quieter load cell and "
          "a better friction model on that link, not a retune."]
lines += ["", "With both sensors quiet what is left is the model's residual (friction at the reversals, the "
          "overlap, the chain). Position noise reaches the force through the observer's velocity, which the "
          "piston-flow feedforward multiplies by the hydraulic stiffness (`th2`, about 216 kN/m on link 3: "
          "0.1 mm/s of velocity noise is 22 N/s of force rate). "
          "**The disturbance observer's form** (`DobTuning::Measured`, `ArcTuning::DESIGN`): the force state is "
          "the load cell's reading (`l1 = 1`), and the disturbance rate follows the model's one-sample residual "
          "with a pole at 3 Hz. On links 3 and 4 what the model misses is its residual (spool, overlap, "
          "friction), not the velocity noise, so the feedback takes the measured force rather than the design "
          "note's model-filtered one (a double pole at 30 Hz, `l1 = 0.61` on the force). A 3 Hz rate does not "
          "cover a gain error by itself; the adaptation does (the ablation below). Under position mode's outer "
          "loop the force loop keeps the double pole (`ArcTuning::POSITION`), so that the position loop's "
          "stiffness does not act on the load cell's noise and the coupling force's. The adaptation's "
          "projection floor is 0.1 (the design note's 0.3): the estimate corner Be +50 %, Kt +30 %, A +15 %, "
          "Vt -30 % needs factors near 0.3. The 1.5 Hz spring's error is broadband, not periodic, so learning "
          "it per period cannot help. The design note's 0.47 / 0.59 % were measured on a plant whose DVRT has "
          "only its 12-bit quantization, no 5 um noise: this table's DVRT-quiet column (the same what-if) is "
          "that figure's counterpart.", ""]

# 3. neighbours, with and without the coupling feedforward
lines += ["## Neighbours moving, link 3 spring (stationary x0), with and without the coupling feedforward", "", HEAD]
for name in ["neighbor-link2-0.5hz", "neighbor-link2-1.0hz", "neighbor-link4-0.5hz", "neighbor-link4-1.0hz"]:
    for c in ["on", "off"]:
        d = arc("--scenario", name, "--coupling", c)
        lines.append(row(f"`--scenario {name} --coupling {c}`", d, "<= 1 %", pct(d, 1.0)))
lines += ["", "A stationary spring's reference is only tens of newtons: the 0.5 Hz rows' percentages are of "
          "that small force (see RMS err N).", "",
          "**The whole-chain observer** (`src/control/chain_observer.rs`; `--coupling on`, the spring and force "
          "modes). The load cells measure the whole force each actuator puts on the chain (seal friction and end "
          "stops included), so the four of them give every link's acceleration through the chain's "
          "`M(theta)^-1` (thesis 2.4, Table 2.3). One steady-state Kalman filter on the four links' position, "
          "velocity and load force takes all four load cells as inputs and all four DVRTs as measurements; its "
          "gains are designed on the tail straight, and each sample adds the configuration's and the "
          "velocities' share (`M` at the measured angles, `c` at the estimated velocities) to its prediction. "
          "Its estimate of each link's load replaces that link's own observer's in `arc`: the chain's model gives "
          "each link the force its neighbours' motion puts on it, which a link's own observer can only absorb "
          "in its random-walk load force. Its random walk is 1000 N^2/s per link (a link's own observer's is "
          "10000, its load force absorbing the coupling too); the vcuuv plant's water is only added mass and "
          "drag, and 1000 leaves the filter able to follow the water's forces the chain does not model. "
          "Position mode over `arc` keeps the per-link coupling force: the chain's acceleration carries the "
          "neighbours' load-cell noise, which the position loop's stiffness (its reference is a spring of the "
          "loop's gain) turns into valve noise, and position mode's coupling is the chain's inverse dynamics of "
          "the planned motion already. Cost, a timing on this machine (so not rerun here): `cargo bench --bench "
          "loop -- compute --cycles 20000 --all-arc --coupling` (every link on arc, the chain observer every "
          "cycle) p99 4.6 us, against 2.9 us with `--all-arc` alone (docs/bench.md); the goal is 10 us.", ""]

# 4. estimates off
lines += ["## Estimates off (1.5 Hz spring)", "", HEAD]
cases = ["be=-0.5", "be=0.5", "kt=-0.3", "kt=0.3", "a=-0.15", "a=0.15", "vt=-0.3", "vt=0.3",
         "be=-0.5,kt=-0.3,a=-0.15,vt=0.3", "be=0.5,kt=0.3,a=0.15,vt=-0.3",
         "be=-0.5,kt=0.3,a=-0.15,vt=-0.3", "be=0.5,kt=-0.3,a=0.15,vt=0.3"]
for pe in cases:
    d = arc("--scenario", "spring-1.5hz", "--param-error", pe)
    lines.append(row(f"`--param-error {pe}`", d, "<= 1 %", pct(d, 1.0)))
lines.append("")

# 5. the thesis's failure
lines += ["## The thesis's failure: Appendix B's ballpark estimates (Vt 0.02 m^3, 127 times the vehicle's)", "", HEAD]
appb = f"{TMP}/appendix-b.csv"
for c in ["slide3", "arc"]:
    d = run("--scenario", "spring-1.5hz", "--controller", c, "--estimates", "appendix-b",
            csv_out=appb if c == "arc" else None)
    lines.append(row(f"`--controller {c} --estimates appendix-b`", d, "arc <= 1 %, no saturation",
                     pct(d, 1.0) if c == "arc" else False))
with open(appb) as f:
    ab = list(csv.DictReader(f))
ab5 = min(ab, key=lambda x: abs(float(x["t_s"]) - 5.0))
lines += ["",
          "Appendix B's volume makes arc's factors about 116 and 118 at 80 s (`--duration 80`), and arc starts "
          "them at 1. The covariance bound is relative (trace(P) at most 4 times the larger factor's square) and "
          "the start trusts the estimates to an order of magnitude (variance 100; `ArcTuning::DESIGN`): an "
          "absolute bound such as the design note's 4 is a standard deviation of about 1.4, a percent of a "
          "factor near 100, and would treat the factors as nearly known. "
          f"At 5 s rho1 = {float(ab5['rho1']):.1f}, rho2 = "
          f"{float(ab5['rho2']):.1f}, at 20 s {float(ab[-1]['rho1']):.1f}, {float(ab[-1]['rho2']):.1f}.", ""]

# 6. stiffness range
lines += ["## Stiffness range (1.0 Hz spring)", "", HEAD]
for ks in [2000, 5000, 50000, 100000]:
    d = arc("--scenario", "spring-1.0hz", "--ks", str(ks))
    lines.append(row(f"`--ks {ks}`", d, "<= 1 %", pct(d, 1.0)))
lines.append("")

# 6b. force mode: steps and a 5 Hz sine (the link free, so small and fast enough to stay off its stops)
lines += ["## Force mode: steps and a 5 Hz sine (link 3)", "",
          "Force mode on a free link accelerates it: a force held longer drives the rod into its end stop "
          "(`--force sine:100:1` reaches the 15 mm stop). So the steps are +-50 N at 2 Hz and the sine 5 Hz, "
          "which keep the rod inside +-8 mm.", "", HEAD]
d = arc("--force", "sine:100:5", plot="arc-force-sine-5hz.png")
lines.append(row("`--force sine:100:5`", d, "<= 1 %", pct(d, 1.0)))
sine_nf = arc("--force", "sine:100:5", "--plant", what_if_plant(None, None, coulomb=0.0))
steps_csv = f"{TMP}/steps.csv"
d = arc("--force", "square:50:2", csv_out=steps_csv, plot="arc-force-steps.png")
lines.append(row("`--force square:50:2` (RMS over the steps' transients)", d, "stable", d["stable"]))
lines.append("")


def step_figures(path, settle_s=5.0):
    with open(path) as f:
        r = list(csv.DictReader(f))
    t = [float(x["t_s"]) for x in r]
    ref = [float(x["f_ref_n"]) for x in r]
    fo = [float(x["force_n"]) for x in r]
    dt = t[1] - t[0]
    edges = [i for i in range(1, len(t)) if abs(ref[i] - ref[i - 1]) > 1e-9 and t[i] >= settle_s]
    out = []
    for k, i in enumerate(edges):
        j = edges[k + 1] if k + 1 < len(edges) else len(t)
        step = ref[i] - ref[i - 1]
        sgn = 1.0 if step > 0 else -1.0
        e = [(fo[m] - ref[i]) * sgn for m in range(i, j)]
        over = max(0.0, max(e)) / abs(step) * 100.0

        def settle(band):
            late = [m for m, v in enumerate(e) if abs(v) > band * abs(step)]
            return (late[-1] + 1) * dt * 1e3 if late else 0.0
        out.append((settle(0.05), settle(0.02), over))
    return out


sf = step_figures(steps_csv)
med = lambda v: sorted(v)[len(v) // 2]
s5, s2, ov = [x[0] for x in sf], [x[1] for x in sf], [x[2] for x in sf]
lines += [f"Steps of 100 N ({len(sf)} edges after 5 s): settling to within 5 % in {med(s5):.0f} ms (median, "
          f"largest {max(s5):.0f} ms), within 2 % in {med(s2):.0f} ms (largest {max(s2):.0f} ms, of a 250 ms "
          f"half period: the 2 N band is twice the load cell's noise); overshoot {med(ov):.1f} % (median, "
          f"largest {max(ov):.1f} %). The valve's rate limit (0.25 per cycle) is reached at each edge.", "",
          f"The 5 Hz sine's error is odd harmonics (15-45 Hz) from the seal's Coulomb friction at the rod's "
          f"reversals, ten a second: on the plant with it removed (a what-if, as the noise budget) the sine is "
          f"{sine_nf['rms_error_pct']:.2f} % ({sine_nf['rms_error_n']:.2f} N).", "",
          "![arc, force steps](img/arc-force-steps.png)", ""]

# 7. adaptation: Be estimated 50 % low (both factors truly 2), then the link still
conv = f"{TMP}/converge.csv"
still = f"{TMP}/still.csv"
arc("--scenario", "spring-1.5hz", "--param-error", "be=-0.5", "--duration", "20", csv_out=conv)
arc("--scenario", "spring-1.5hz", "--x0-amp-mm", "0", "--duration", "30", csv_out=still)


def trace(path):
    with open(path) as f:
        r = list(csv.DictReader(f))
    return [float(x["t_s"]) for x in r], [float(x["rho1"]) for x in r], [float(x["rho2"]) for x in r]


t, r1, r2 = trace(conv)
nominal = f"{TMP}/nominal.csv"
arc("--scenario", "spring-1.5hz", csv_out=nominal)
_, n1, n2 = trace(nominal)
link1 = f"{TMP}/link1.csv"
amp1 = 8.0 / KA_DEG_PER_M[0] * 1e3
arc("--scenario", "spring-1.5hz", "--link", "1", "--ks", f"{20000.0 * AREA_RATIO[0] * 4.14 / amp1:.0f}",
    "--x0-amp-mm", f"{amp1:.2f}", "--force-limit", f"{450.0 * AREA_RATIO[0]:.0f}", csv_out=link1)
_, l1, l2 = trace(link1)
k5 = min(range(len(t)), key=lambda i: abs(t[i] - 5.0))
ts, s1, s2 = trace(still)
import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt
fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=False)
ax[0].plot(t, r1, label="rho1 (flow gain)")
ax[0].plot(t, r2, label="rho2 (velocity gain)")
ax[0].axhline(2.0, color="k", ls="--", lw=0.8, label="truth (Be estimated 50 % low)")
ax[0].axhspan(1.8, 2.2, color="g", alpha=0.1, label="within 10 %")
ax[0].set_title("spring 1.5 Hz, Be estimate -50 %")
ax[0].legend(fontsize=8)
ax[1].plot(ts, s1, label="rho1")
ax[1].plot(ts, s2, label="rho2")
ax[1].set_title("link still (x0 amplitude 0), nominal estimates")
ax[1].set_xlabel("t, s")
ax[1].legend(fontsize=8)
fig.tight_layout()
fig.savefig(f"{IMG}/arc-adaptation.png", dpi=90)
lines += ["## Adaptation", "",
          f"Be estimated 50 % low, so both adapted factors are truly 2 (`--param-error be=-0.5 --csv`): at 5 s "
          f"rho1 = {r1[k5]:.3f}, rho2 = {r2[k5]:.3f} ({100 * abs(r1[k5] / 2 - 1):.0f} % and "
          f"{100 * abs(r2[k5] / 2 - 1):.0f} % from the truth; goal 10 %); at 20 s {r1[-1]:.3f}, {r2[-1]:.3f}. "
          "With the link still (`--x0-amp-mm 0`) over 30 s: rho1 in "
          f"[{min(s1):.3f}, {max(s1):.3f}], rho2 in [{min(s2):.3f}, {max(s2):.3f}] (no drift: the update is held "
          "while the regressor is below the position noise a raw position difference would carry, and trace(P) is bounded).", "",
          "Where the factors settle with exact estimates (true value 1): the 1.5 Hz spring at 20 s rho1 = "
          f"{n1[-1]:.3f}, rho2 = {n2[-1]:.3f}; link 1 at its own scale (the first row of the table above) "
          f"{l1[-1]:.3f}, {l2[-1]:.3f}. So the Be -50 % case at 5 s is {r1[k5] / (2 * n1[k5]):.3f} and "
          f"{r2[k5] / (2 * n2[k5]):.3f} times twice the exact run's factors at 5 s: the Be error is taken out "
          "in 5 s, and what is left from the truth is where they settle. On a spring the piston-flow and "
          "velocity terms of the force rate nearly cancel (their difference, `Ks / th2`, is 9 % of each on link "
          "3), so the regressors are nearly collinear, and a force rate the model leaves out moves both "
          "factors along that line. The seal's viscous friction is one, so `arc` models it "
          "(`LinkModel::seal_viscous_n_s_per_m`, from the plant description, in the regression, the disturbance "
          "observer and the feedforward): the load cell sees the pressure's force less `b x'` (100 N s/m on "
          "link 3), whose rate `b x''` is 5 % of the spring's `Ks x'` at 1.5 Hz. What is left of the factors' "
          "offset is not the leakage (1e-14 m^3/s/Pa: 0.3 % of the piston flow) and is not traced. The "
          "regression's piston term is the observer's mean velocity over the sample, as in the disturbance "
          "observer: a raw position difference `xm[k] - xm[k-1]` (the design note's) carries the DVRT's noise "
          "times the hydraulic stiffness (4 MN/m on link 1: tens of newtons a sample), which the loop would "
          "feed back into the flow regressor.", "",
          "![adaptation](img/arc-adaptation.png)", ""]

# 8. ablation: arc without each piece, 1.5 Hz spring, nominal and Kt -30 %
lines += ["## Ablation: arc without each piece (1.5 Hz spring)", "", HEAD]
for pe in [None, "kt=-0.3"]:
    for piece in [None, "preview", "adaptation", "disturbance-observer", "adaptation,disturbance-observer",
                  "kalman-velocity", "dead-zone-inverse", "friction"]:
        args = ["--scenario", "spring-1.5hz"]
        if pe:
            args += ["--param-error", pe]
        if piece:
            args += ["--arc-without", piece]
        d = arc(*args)
        lines.append(row(f"`{' '.join(args[2:]) or 'the whole design'}`", d, "-", True))
# the disturbance observer's worth on the rows it matters for, measured live
DOB_ROWS = [("link 3's springs at 1.0 Hz", ["--scenario", "spring-1.0hz"], "pct"),
            ("at 1.5 Hz", ["--scenario", "spring-1.5hz"], "pct"),
            ("the 0.25 Hz spring", ["--scenario", "spring-0.25hz"], "n"),
            ("Ks 2 kN/m", ["--scenario", "spring-1.0hz", "--ks", "2000"], "n"),
            ("Ks 100 kN/m", ["--scenario", "spring-1.0hz", "--ks", "100000"], "pct"),
            ("link 1 at its own scale", ["--scenario", "spring-1.5hz", "--link", "1", "--ks", "46966",
                                         "--x0-amp-mm", "7.93", "--force-limit", "2025"], "pct"),
            ("link 4 at its own scale", ["--scenario", "spring-1.5hz", "--link", "4", "--ks", "11421",
                                         "--x0-amp-mm", "3.26", "--force-limit", "202"], "pct"),
            ("link 4 moving beside the spring at 0.5 Hz", ["--scenario", "neighbor-link4-0.5hz", "--coupling",
                                                           "on"], "n"),
            ("the estimate corner Be +50 %, Kt +30 %, A +15 %, Vt -30 %",
             ["--scenario", "spring-1.5hz", "--param-error", "be=0.5,kt=0.3,a=0.15,vt=-0.3"], "pct"),
            ("Appendix B", ["--scenario", "spring-1.5hz", "--estimates", "appendix-b"], "pct")]
dob = []
for label, a, unit in DOB_ROWS:
    w, wo = arc(*a), arc(*a, "--arc-without", "disturbance-observer")
    f = (lambda d: f"{d['rms_error_n']:.2f} N") if unit == "n" else (lambda d: f"{d['rms_error_pct']:.2f} %")
    dob.append(f"{label} {f(w)} -> {f(wo)}")
lines += ["", "The goal column does not apply here; `met` is always yes. With nominal estimates the "
          "adaptation or the disturbance observer can go; at Kt -30 % the adaptation carries the gain "
          "error (the disturbance rate's 3 Hz pole does not), and without both the error is 15 %. The "
          "disturbance observer on the rows it matters for, with -> without (`--arc-without "
          "disturbance-observer` added; no build needed): " + "; ".join(dob) + ". Without it the springs "
          "and the stiff cases gain a few hundredths; the slow, soft and neighbour-driven cases, where the "
          "force the model misses changes slower than the loop, lose the most, and nothing stands behind "
          "the adaptation. It stays on.", ""]

# 9. position mode, as deployed (the position PID), through the daemon's own configuration
import re
import tomllib
EXAMPLE = "systemd/finforced.toml"
with open(EXAMPLE) as f:
    example = f.read()


def config_variant(name, freq, amps, link3_position, position_hz=3.0, coupling=False, text=None):
    t = example if text is None else text
    t = re.sub(r"(?m)^freq_hz = .*$", f"freq_hz = {freq}", t, count=1)
    t = re.sub(r"(?m)^amp_deg = .*$", "amp_deg = [" + ", ".join(f"{a:.1f}" for a in amps) + "]", t, count=1)
    t = re.sub(r"(?m)^coupling_feedforward = .*$", f"coupling_feedforward = {'true' if coupling else 'false'}", t,
               count=1)
    t = re.sub(r"(?m)^position_hz = [0-9.]+", f"position_hz = {position_hz:.1f}", t)
    if link3_position:
        # link 3 as a position link, with the position links' loop and force limit (not the spring's 450 N)
        t = t.replace('mode = "spring"', f'mode = "position"\nposition_hz = {position_hz:.1f}')
        t = re.sub(r"(?m)^force_limit_n = 450.0.*$", "force_limit_n = 2000.0", t, count=1)
    tomllib.loads(t)
    path = f"{TMP}/{name}.toml"
    with open(path, "w") as f:
        f.write(t)
    return path


# position mode's periodic feedforward learns the swim in about 20 s (its rates, 1/s and 0.5/s,
# are at the coupled tail's stability edge), so the configuration rows are judged from 20 s to
# 40 s, with the figure while it learns (5-20 s) beside
LEARNED = ("--duration", "40", "--settle", "20")
LEARNING = ("--duration", "20", "--settle", "5")


def config_run(path):
    def one(window):
        out = subprocess.run([FINSIM, "config", "--config", path, "--json", *window], check=True,
                             capture_output=True, text=True).stdout
        return json.loads(out)
    learned, learning = one(LEARNED), one(LEARNING)
    for l, w in zip(learned["links"], learning["links"]):
        l["learning_pct"] = w["rms_error_pct"]
    return learned


PHEAD = ("| case | link | mode | RMS error | RMS reference | error % | goal | met | rod force peak/RMS | sat % | RMS du "
         "| max du | smooth | error % while learning (5-20 s) |\n"
         "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")


def prow(label, n, l):
    pos = l["mode"] == "position"
    k, unit = (1e3, "mm") if pos else (1.0, "N")
    goal = "<= 3 %, peak/RMS <= 2" if pos else "<= 1 %"
    p = l["rms_error_pct"]
    met = p is not None and ((p <= 3.0 and l["force_peak_over_rms"] <= 2.0) if pos else p <= 1.0)
    ptxt = "-" if p is None else f"{p:.2f}"
    lp = l.get("learning_pct")
    ltxt = "-" if lp is None else f"{lp:.2f}"
    return (f"| {label} | {n + 1} | {l['mode']} | {l['rms_error'] * k:.3f} {unit} | {l['rms_reference'] * k:.3f} {unit} | "
            f"{ptxt} | {goal} | {'yes' if met else '**no**'} | {l['force_peak_over_rms']:.2f} | "
            f"{100 * l['saturation_fraction']:.2f} | {l['u_rms_step']:.4f} | {l['u_max_step']:.3f} | "
            f"{smooth(l['saturation_fraction'], l['u_rms_step'], l['u_max_step'])} | {ltxt} |")


lines += ["## Position mode and the example configuration (`finsim config`)", "",
          "`finsim config --config FILE --json` runs a finforced configuration's four links offline: the daemon's "
          "own `Params` and tail controller (fault logic, coupling, feedforward, every link, the swim wave) "
          "against the plant, every frame arriving, no CAN. Position links are judged by the piston position against the swim reference, the rest "
          "by the rod force. These rows are judged from 20 s to 40 s (`finsim config --duration 40 --settle 20`): "
          "the position loop's periodic feedforward (below) learns the swim in about 20 s, so the 5 s settle of "
          "the force rows would judge its learning. The last column gives that figure, from 5 s to 20 s "
          "(`--duration 20 --settle 5`). The learning rates are at the coupled tail's stability edge, so they "
          "are not raised to shorten it.", "",
          "Position mode with `position_hz` (the example: 3 Hz on links 1, 2 and 4) is a loop over arc "
          "(`src/control/position.rs`): the force reference is a spring of `kp = meff (2 pi position_hz)^2` to "
          "the swim position with damping 0.7 and an integral, plus two feedforwards. The first is the tail's "
          "inverse dynamics along every link's reference (`src/control/inverse.rs`: `(M(theta) theta'' + c)_n / "
          "d_n` plus the load's drag, from Table 2.3's chain), exact and noise-free because the references are "
          "known ahead; it is what lets the loop stay at 3 Hz, below the chain's hydraulic modes (4 Hz is "
          "unstable with all four links swimming). The second is a force learned at the swim frequency and its "
          "third harmonic (adaptive feedforward cancellation: each harmonic's error demodulated and driven to "
          "zero through the inverse of the loop's own response `1 / (kp - m w^2 + j kd w)`, at 1/s and 0.5/s). "
          "Without it the loop leaves an error at the fundamental, what arc's force tracking leaves on the big "
          "links under these loads; with it the "
          "rest is the harmonics and noise. `position_hz = 0` is the PID straight to the valve (the second "
          "table), which limit-cycles at the chain's 3 Hz mode.", "",
          "### The loop over arc (`position_hz = 3`, coupling feedforward off, as the example)", "", PHEAD]
d = config_run(EXAMPLE)
for n, l in enumerate(d["links"]):
    lines.append(prow("`systemd/finforced.toml` as shipped", n, l))
ex = tomllib.loads(example)
amps = list(ex["swim"]["amp_deg"])
amps4 = [a if a > 0 else 8.0 for a in amps]


def position_rows(position_hz, coupling, tag):
    rows = []
    for freq in [1.0, 2.0]:
        path = config_variant(f"swim-all-{freq}-{tag}", freq, amps4, True, position_hz, coupling)
        for n, l in enumerate(config_run(path)["links"]):
            rows.append(prow(f"all four swimming {amps4} deg at {freq} Hz", n, l))
    for n in range(4):
        alone = [a if i == n else 0.0 for i, a in enumerate(amps4)]
        path = config_variant(f"swim-alone-{n + 1}-{tag}", 1.0, alone, True, position_hz, coupling)
        l = config_run(path)["links"][n]
        rows.append(prow(f"link {n + 1} alone, {amps4[n]} deg at 1 Hz", n, l))
    return rows


lines += position_rows(3.0, False, "arc")
stiff = re.sub(r"(?m)^ks_n_per_m = .*$", "ks_n_per_m = 60000.0", example, count=1)
stiff_path = f"{TMP}/spring-60k.toml"
with open(stiff_path, "w") as f:
    f.write(stiff)
for n, l in enumerate(config_run(stiff_path)["links"]):
    lines.append(prow("the example with link 3 at Ks 60 kN/m", n, l))
coupled = config_variant("spring-60k-coupled", 1.0, amps, False, 3.0, True, text=stiff)
for n, l in enumerate(config_run(coupled)["links"]):
    lines.append(prow("the same with the coupling feedforward on", n, l))
lines += ["",
          "The example's spring is the thesis's Ks 20 kN/m, x0 4.14 mm at 1 Hz. With links 1 and 2 swimming, "
          "that soft spring lets link 3 swing into its 15 mm end stops (the first rows' link 3), where no "
          "force controller can hold a spring, and link 4 beside it follows worst. finforced says so at start (an "
          "advisory, `src/daemon/advisory.rs`): the swimming links' planned accelerations through the straight "
          "tail's mass matrix, added to the spring and load's own response, predict link 3 at 24 mm, and "
          "34 kN/m as the softest spring that stays within the 13 mm soft limit (the rod force that prediction "
          "implies is within 4 % of `finsim config`'s at 35-100 kN/m; a 2 Hz swim drives the 60 kN/m spring at "
          "its 2.11 Hz resonance, predicted past 40 mm, and `finsim config` puts link 3 in its end stops there, "
          "93.6 % RMS error). `tools/demo` stiffens it live "
          "to 60 kN/m and calms the wave (the Ks 60 kN/m rows: the full wave, where every position link meets "
          "its goal once the periodic feedforward has learned). The coupling feedforward (the "
          "whole-chain observer for the spring, the neighbours' measured accelerations for the position "
          "links' load models) helps a spring beside PID-held neighbours (the neighbour rows above) "
          "but, beside links on this loop, the position links' part feeds an oscillation through links 2-4 "
          "(the last rows), so the example turns it off.", "",
          "Links held still beside a moving one (the \"alone\" rows) drop `arc`'s dead-zone inverse: position "
          "mode tells `arc` the piston speed the swim plans, and a planned hold stays inside the spool overlap "
          "(the spring section above says why). Link 4 alone misses peak/RMS 2: its own force is 7 N RMS, and "
          "the seal friction's step at each velocity reversal (about 5 N) is what peaks.", "",
          "The 2 Hz full wave's link 4 misses 3 %, the largest part of its error at the swim's 5th harmonic "
          "(10 Hz). The learned feedforward takes the fundamental and the 3rd harmonic only: at 10 Hz the force "
          "loop's lag and the chain's hydraulic modes depart from the loop's mass model "
          "`1 / (kp - m w^2 + j kd w)`, and a harmonic past the loop's bandwidth needs its real response, "
          "identified. For the same reason the loop does not track above 2 Hz, though the swim accepts up to "
          "5 Hz: there position mode is stable but does not track, and says so: "
          "`finforced --check-config`, `finsim config` and finforced's log at start or reload name the "
          "swimming position links, and the reply to a `finctl swim --freq` past 2 Hz carries the same "
          "note (`src/daemon/advisory.rs`).", "",
          "### The PID straight to the valve (`position_hz = 0`, coupling feedforward on)", "",
          PHEAD]
lines += position_rows(0.0, True, "pid")
lines += [""]


# 10. smoothness: the valve step per cycle, at the velocity reversals and away from them
def du_split(path, settle_s=5.0, half_window=4):
    """RMS and largest valve step per cycle: all, within +-half_window cycles of a reversal of the
    piston's velocity, and elsewhere; and the share of the step's energy above 50 Hz."""
    import numpy as np
    d = np.genfromtxt(path, delimiter=",", names=True)
    t, u, x = d["t_s"], d["u"], d["x_m"]
    du = np.r_[0.0, np.diff(u)]
    v = np.convolve(np.gradient(x, t), np.ones(9) / 9, mode="same")
    keep = t >= settle_s
    near = np.zeros(len(t), dtype=bool)
    for i in np.where((np.sign(v[1:]) != np.sign(v[:-1])) & keep[1:])[0]:
        near[max(0, i - half_window):i + half_window + 1] = True
    rms = lambda m: float(np.sqrt(np.mean(du[m] ** 2))) if m.any() else 0.0
    top = lambda m: float(np.abs(du[m]).max()) if m.any() else 0.0
    spec = np.abs(np.fft.rfft(du[keep])) ** 2
    fr = np.fft.rfftfreq(int(keep.sum()), t[1] - t[0])
    return {"all": (rms(keep), top(keep)), "near": (rms(keep & near), top(keep & near)),
            "else": (rms(keep & ~near), top(keep & ~near)), "near_share": float((keep & near).sum() / keep.sum()),
            "hf": float(spec[fr > 50.0].sum() / spec.sum())}


n_ok = sum(1 for ok, _, _ in SMOOTH if ok)
cases = [("link 3, `--scenario spring-1.5hz`", ["--scenario", "spring-1.5hz"]),
         ("the same, both sensors quiet (a what-if plant, as in the noise budget)",
          ["--scenario", "spring-1.5hz", "--plant", what_if_plant(0.01, 1e-7)]),
         ("the same, no Coulomb friction (a what-if plant)",
          ["--scenario", "spring-1.5hz", "--plant", what_if_plant(None, None, coulomb=0.0)])]
for n in [1, 4]:
    amp_mm = 8.0 / KA_DEG_PER_M[n - 1] * 1e3
    ks = 20000.0 * AREA_RATIO[n - 1] * 4.14 / amp_mm
    cases.append((f"link {n} at its own scale (as above)",
                  ["--scenario", "spring-1.5hz", "--link", str(n), "--ks", f"{ks:.0f}", "--x0-amp-mm",
                   f"{amp_mm:.2f}", "--force-limit", f"{450.0 * AREA_RATIO[n - 1]:.0f}"]))
n_rms = sum(1 for _, r, _ in SMOOTH if r <= 0.01)
n_rms2 = sum(1 for _, r, _ in SMOOTH if 0.01 < r <= 0.02)
n_big = sum(1 for _, r, _ in SMOOTH if r > 0.05)
n_top = sum(1 for _, _, m in SMOOTH if m > 0.25 + 1e-9)
lines += ["## Smoothness: the valve step per cycle", "",
          f"The goal for every row: saturation <= 1 % of cycles, RMS valve step <= 0.01 per cycle, "
          f"largest <= 0.25 (the `smooth` column). **{n_ok} of the {len(SMOOTH)} rows above meet it: the RMS step "
          f"misses.** {n_rms} rows have it within 0.01, {n_rms2} more within 0.02, {n_big} are above 0.05 (the "
          "small link 4, the position tables, arc without its Kalman velocity). Saturation exceeds 1 % only in "
          "slide3's row from Appendix B's estimates (the thesis's failure, reproduced). arc limits its own "
          "command's step to 0.25 a cycle (`ArcTuning::rate_limit`), so its largest step meets the goal by "
          f"construction in its force rows; {n_top} rows step further (slide3's from Appendix B's estimates, and "
          "position rows: their `max du` column says which). Where the "
          "RMS step comes from (`finsim run --controller arc --csv`, the step split at the piston's velocity "
          "reversals, +-10 ms around each, from 5 s):", "",
          "| case | RMS du | max du | RMS du at the reversals | max du at the reversals | RMS du elsewhere | "
          "max du elsewhere | share of cycles at reversals | share of the step's energy above 50 Hz |",
          "|---|---|---|---|---|---|---|---|---|"]
splits = []
for i, (label, args) in enumerate(cases):
    path = f"{TMP}/smooth-{i}.csv"
    arc(*args, csv_out=path)
    q = du_split(path)
    splits.append(q)
    lines.append(f"| {label} | {q['all'][0]:.4f} | {q['all'][1]:.3f} | {q['near'][0]:.4f} | {q['near'][1]:.3f} | "
                 f"{q['else'][0]:.4f} | {q['else'][1]:.3f} | {100 * q['near_share']:.1f} % | {100 * q['hf']:.0f} % |")
lines += ["",
          "On link 3's spring the step at the reversals is about five times the step elsewhere, and the largest "
          "step of all is there: the velocity changes sign, and with it the friction compensation's "
          "`tanh(v / vs)` switch of the estimated Coulomb force and the piston-flow feedforward. Without "
          f"Coulomb friction the reversal step is {splits[2]['near'][0]:.4f} against {splits[0]['near'][0]:.4f}; "
          f"away from the reversals the step is {splits[0]['else'][0]:.4f}, and half "
          f"of it is the sensors' noise (both quiet: {splits[1]['else'][0]:.4f}). So the 1.5 Hz spring misses "
          f"the RMS goal by {splits[0]['all'][0] - 0.01:.3f}, "
          "most of it the friction compensation at the 6.8 % of cycles around a reversal. On the small links "
          "the step is the sensors' noise: link 4's force is a twentieth of link 1's, so the same 1 N of "
          "load-cell noise and 5 um of DVRT noise are about twenty times more valve through the same 30 Hz pole "
          "placement, and almost all of the step's energy is above 50 Hz, beyond what the loop tracks. Position "
          "mode adds its outer loop's gains on the DVRT (the position tables' `RMS du`). A smaller step (slower "
          "placed poles, a smoother friction switch, poles placed per link for its force scale, a command filter "
          "above the loop's band) moves every tracking row above; what was measured is in docs/experiments.md. "
          "**The friction switch's velocity scale.** The feedforward's `tanh(v / vs)` is the seal's own law "
          "(`Fc tanh(v / vs)` with the plant description's 1 mm/s, `model::plant::COULOMB_V_SCALE_M_S`, the law "
          "`finsim fit` fits; `LinkModel::coulomb_v_scale_m_s`) taken in expectation over the observer's velocity "
          "error: for a Gaussian error of the observer's steady-state standard deviation `sd` (the Riccati "
          "solution's), `E[tanh((v + e) / vs)]` is `tanh(v / sqrt(vs^2 + pi sd^2 / 2))` to within 0.031 (through "
          "`tanh(x) ~ erf(sqrt(pi) x / 2)`; `control::arc::friction_scale`, whose test checks it by quadrature). "
          "Links 1-4 get 1.02 / 1.08 / 1.13 / 1.67 mm/s (`sd` 0.17 / 0.33 / 0.43 / 1.07 mm/s): a link whose "
          "velocity is known to a tenth of the seal's scale switches as the seal does, and link 4, which does "
          "not know the sign of a velocity under 1 mm/s, switches over the width it knows it at. The spool's "
          "two placed poles (`ArcTuning::poles_hz`) are 80 and 150 Hz, faster than the spool's own 60 Hz.", ""]



def margins(path):
    out = subprocess.run([FINSIM, "margins", "--config", path, "--chirp", "--json"], check=True,
                         capture_output=True, text=True).stdout
    return json.loads(out)


def gm(g):
    return "-" if g is None else f"{g:.2f} ({20 * math.log10(g):.1f} dB)"


# the whole tail as springs on the wave (`finsim tail` + `finsim config`), goal rows
TAIL_FACTOR = 2.0
TAIL_CORNERS = [(1.5, 1.3), (1.5, 0.7), (0.5, 1.3), (0.5, 0.7)]
_plant = tomllib.loads(subprocess.run([FINSIM, "plant", "vcuuv"], check=True, capture_output=True,
                                      text=True).stdout)


def tail_cfg(name, freq, factor, scale=None):
    path = pathlib.Path(TMP, f"tail-{name}.toml")
    path.unlink(missing_ok=True)
    subprocess.run([FINSIM, "tail", "--freq", str(freq), "--factor", str(factor), "--allow-past-soft-limit",
                    "--out", str(path)], check=True, capture_output=True, text=True)
    if scale:
        be, kt = scale
        ps = _plant["hpu"]["setpoint_pa"]
        out, n = [], 0
        for line in path.read_text().splitlines():
            out.append(line)
            if line.strip() == "[[link]]":
                l = _plant["links"][n]
                out.append(f"estimates = {{ area_m2 = {l['area_m2']!r}, kt = {l['valve']['kt'] * kt!r}, "
                           f"ps_pa = {ps!r}, volume_m3 = {l['volume_m3']!r}, "
                           f"bulk_modulus_pa = {l['bulk_modulus_pa'] * be!r} }}")
                n += 1
        path.write_text("\n".join(out) + "\n")
    cfg = tomllib.loads(path.read_text())
    ks = [l["ks_n_per_m"] for l in cfg["link"]]
    out = subprocess.run([FINSIM, "config", "--config", str(path), "--json", "--duration", "25", "--settle", "5"],
                         check=True, capture_output=True, text=True).stdout
    return ks, json.loads(out)


def tail_row(label, freq, ks, d, goal_pct):
    cells, missed = [], []
    for n, l in enumerate(d["links"]):
        err, ref = l["rms_error"], l["rms_reference"]
        ok = (err <= max(goal_pct / 100 * ref, 1.0) and l["soft_limit_fraction"] == 0.0
              and l["saturation_fraction"] <= 0.01)
        if not ok:
            missed.append(str(n + 1))
        cells.append(f"{l['rms_error_pct']:.2f} ({err:.2f} N)" + ("" if ok else " **no**"))
    soft = max(100 * l["soft_limit_fraction"] for l in d["links"])
    sat = max(100 * l["saturation_fraction"] for l in d["links"])
    met = "yes" if not missed else "**no**: link" + ("s " if len(missed) > 1 else " ") + ", ".join(missed)
    return (f"| {label} | {freq:g} | " + " / ".join(f"{k / 1e3:.1f}" for k in ks) + " | " + " | ".join(cells)
            + f" | {soft:.1f} | {sat:.2f} | {met} |")


tail_lines = ["| case | swim Hz | Ks kN/m, links 1-4 | link 1 error % (N) | link 2 | link 3 | link 4 | soft limit % "
              "(worst) | saturated % (worst) | met |", "|---|---|---|---|---|---|---|---|---|---|"]
TAIL_MISSES = []
for freq, goal in [(1.0, 1.0), (2.0, 2.0)]:
    for scale in [None] + TAIL_CORNERS:
        label = ("nominal estimates" if scale is None else
                 f"estimates Be {100 * (scale[0] - 1):+.0f} %, Kt {100 * (scale[1] - 1):+.0f} %")
        tag = f"{freq:g}-" + ("nominal" if scale is None else f"be{scale[0]:g}-kt{scale[1]:g}")
        ks, d = tail_cfg(tag, freq, TAIL_FACTOR, scale)
        r = tail_row(f"factor {TAIL_FACTOR:g}, {label}", freq, ks, d, goal)
        tail_lines.append(r)
for factor in [1.0, 1.5, 3.0]:
    ks, d = tail_cfg(f"1-f{factor:g}", 1.0, factor)
    tail_lines.append(tail_row(f"factor {factor:g}, nominal estimates", 1.0, ks, d, 1.0))

lines += ["## The whole tail as springs on the swim wave (`finsim tail`)", "",
          "`finsim tail --freq F --factor K` writes a finforced configuration of the whole tail: every link an `arc` "
          "spring whose rest point rides the example's wave (amplitudes 4, 6, 8 and 12 degrees, 45 degrees of lag a "
          "link; `x0 = \"swim\"`), the whole-chain observer giving each its neighbours' forces. The rule "
          "(`--rule within`, the default): link `n` at K times its resonant stiffness with its load, "
          "`meff_n (2 pi F)^2`, raised to the softest spring predicted to keep its rod within the 13 mm soft limit "
          "where that is stiffer (every spring free on the chain's piston-space mass matrix, tail straight), held "
          "to `safety.ks_max_n_per_m` (100 kN/m). K = 2 (each spring resonating with its load at 1.41 times the "
          "swim frequency, a little stiffer than resonant, where link 3's sweep in docs/efficiency.md is most "
          "efficient) is the lowest of 1, 1.5, 2 and 3 that meets the 1 Hz goal with nominal estimates; it was "
          "chosen there and then run unchanged at 2 Hz and with the estimates off. Each row is `finsim config "
          "--duration 25 --settle 5` on the `vcuuv` plant; the estimates rows give every link `estimates` with Be "
          "and Kt scaled, the plant unchanged. Goal: each link's RMS force error within 1 % of its RMS reference "
          "at 1 Hz and 2 % at 2 Hz, or 1 N where that is larger; no soft-limit contact; saturation at most 1 % "
          "of cycles.", ""]
lines += tail_lines
lines += ["", "At 2 Hz the rule asks more than the configuration allows: links 1-3 resonate with their loads at "
          "349, 89 and 54 kN/m there, and the springs that keep link 4 inside its soft limit push link 3's "
          "reference (650 N RMS) past its 450 N `force_limit_n`, so the gate holds it (40 % error) and the root, "
          "held to 100 kN/m below its resonance, does not follow its rest point (8.6 %). Raising `ks_max_n_per_m` "
          "and link 3's force limit lets the rule pick 0.5-0.8 MN/m springs, whose first cycles trip the tracking "
          "limit on links 1 and 3 within 0.2 s: a 2 Hz spring tail needs a softer start than a step onto the wave.",
          ""]

pid_tail = config_variant("pid-held", 1.0, [4.0, 6.0, 0.0, 12.0], False, position_hz=0.0)
pid_all = config_variant("pid-all-held", 1.0, [4.0, 6.0, 0.0, 12.0], True, position_hz=0.0)
lines += ["## Loops that settle: margins on the chain and the ringing check (`finsim margins`)", "",
          "`finsim margins --config FILE --chirp --json` linearises the configuration's four loops together on the "
          "chain (`daemon::margins`: the plant of eq. 2.16 past the valve's overlap, no flow-pressure damping, no "
          "Coulomb friction, the chain's piston-space inverse mass matrix with the tail straight; position mode's "
          "PID behind one period's lag and the spool, the loop over `arc` and the springs as force loops whose rod "
          "force follows its reference one period late, the velocity through its estimator's low-pass). A link's "
          "gain margin is the factor on its loop's gains, the others as they are, at which a mode first grows; "
          "`alone` is the same with the other valves closed. Then it runs the ringing check: a 0.5-40 Hz chirp (the "
          "experiment's default amplitudes), then the experiment's valve steps, on each link in turn with the others "
          "holding the tail still, as `finctl ident` runs them, and how long each of them takes after it to stay within ten times its "
          "sensor's noise (0.05 mm, or 10 N for a spring); then each swimming position link's full wave alone for 6 s, "
          "stopped as an operator stops it (its amplitude to 0 over the swim's 0.25 s ramp). Each record runs 3 s past "
          "the excitation, so a link still out of the band then shows about 3 s. Goal: every other link within that "
          "band 2 s after.", ""]
lines += ["| configuration | chain | least damped mode | link | loop | gain margin | alone |",
          "|---|---|---|---|---|---|---|"]
ring = []
for label, path in [("`systemd/finforced.toml` held still", EXAMPLE),
                    ("the same, position mode on the PID (`position_hz = 0`)", pid_tail),
                    ("links 1-4 all in position mode on the PID", pid_all)]:
    m = margins(path)
    d = m["least_damped"]
    for l in m["links"]:
        loop = l["mode"]
        if loop == "position":
            loop = f"loop over arc, {l['position_hz']:g} Hz" if l["position_hz"] > 0 else "PID, 12 rad/s"
        lines.append(f"| {label} | {'stable' if m['stable'] else '**unstable**'} | {d['hz']:.2f} Hz, damping "
                     f"{d['damping']:.3f} | {l['link']} | {loop} | {gm(l['gain_margin'])} | {gm(l['alone'])} |")
    ring.append((label, m["chirps"]))
lines += ["", "| configuration | excited link | held link | peak error during | settled after | error over the last "
          "second | met |", "|---|---|---|---|---|---|---|"]
for label, chirps in ring:
    for c in chirps:
        for h in c["held"]:
            k, unit = (1e3, "mm") if h["mode"] == "position" else (1.0, "N")
            met = c["status"] == "done" and h["settle_s"] <= 2.0 and h["peak_last_s"] <= h["band"]
            lines.append(f"| {label} | {c['signal']} on {c['link']} ({c['status']}) | {h['link']} ({h['mode']}) | "
                         f"{h['peak_during'] * k:.3f} {unit} | {h['settle_s']:.2f} s | {h['peak_last_s'] * k:.3f} {unit} "
                         f"| {'yes' if met else '**no**'} |")
lines += ["", "The PID's crossover (12 rad/s) is past its links' hydraulic damping: on the chain it has a growing mode "
          "past the overlap, and links 1 and 4 are unstable by themselves; the overlap's lock holds them until an "
          "excitation drives them past it, then they limit-cycle. finforced therefore refuses an experiment beside "
          "a position link on the PID and allows it beside the loop over `arc`. The linearisation is the worst case "
          "for the valve loops: it calls the experiment's own hold (4 rad/s) on link 3 unstable although every "
          "experiment on it completes, so it informs and gates nothing; the excitations are the check. After a "
          "neighbour's swim the example's soft spring on link 3 (the least damped mode above) rings and moves links 2 "
          "and 4 through the chain: they decay without a limit cycle but need up to about 4 s (`tests/ident.rs`, "
          "recorded 6 s past the swim); with link 3 holding position instead every held link is in its band within "
          "2.1 s. The position loops' learned periodic force is kept per unit of the wave's size, so it ramps out "
          "with the swim instead of pushing on at the swim frequency once the wave has stopped.", ""]

lines += ["## The demo, and the compute cost", "",
          "The demo's figures from its own MCAP log (the whole system over vcan0: emulator, finforced, finlog) are in "
          "docs/demo.md, written by `tools/demo-report` (it runs `tools/demo`, in the VM where there is no CAN).",
          "", "Compute per cycle with every link on arc: `cargo bench --bench loop -- compute --cycles 20000 "
          "--all-arc` (a timing, so in `tools/bench` and docs/bench.md, not here).", ""]

with open(OUT, "w") as f:
    f.write("\n".join(lines))
